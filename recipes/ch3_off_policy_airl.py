"""Off-policy AIRL (thesis chapter 3): AIRL discriminator + SAC generator + absorbing states.

    python recipes/ch3_off_policy_airl.py env.id=PointMazeLeft-v0 trainer.total_steps=100000 seeds=[0,1,2]
    python recipes/ch3_off_policy_airl.py env.id=Hopper-v5 demos.n_trajectories=10 discriminator.implementation=1

Each seed's run folder gets eval.csv (true and learned-reward returns) and reward.pt, the
learned reward r_psi as an artifact for transfer (recipes/ch5_transfer.py).
"""
import hydra

from airl_torchrl.experiment import job_config
from airl_torchrl.imitation import train_imitation


@hydra.main(config_path="pkg://airl_torchrl.configs", config_name="off_policy_airl", version_base="1.3")
def main(cfg):
    train_imitation(job_config(cfg))


if __name__ == "__main__":
    main()
