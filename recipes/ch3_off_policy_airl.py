"""Off-policy AIRL (thesis chapter 3): AIRL discriminator + SAC generator + absorbing states.

    python recipes/ch3_off_policy_airl.py env.id=PointMazeLeft-v0 trainer.total_steps=100000 seeds=[0,1,2]
    python recipes/ch3_off_policy_airl.py env.id=Hopper-v5 demos.n_trajectories=10 discriminator.implementation=1

Each seed's run folder gets eval.csv (true and learned-reward returns) and reward.pt, the
learned reward r_psi as an artifact for transfer (recipes/ch5_transfer.py).
"""
from airl_torchrl.cli import hydra_main
from airl_torchrl.imitation import train_imitation

main = hydra_main(config_name="off_policy_airl", run=train_imitation)  # a hydra app: -m, --cfg job, ... work

if __name__ == "__main__":
    main()
