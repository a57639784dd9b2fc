"""DAC (thesis 3.1, 3.3.2) with a TD3 generator, or SAC with agent overrides:

    python recipes/ch3_dac.py env.id=Hopper-v5 demos.n_trajectories=4
    python recipes/ch3_dac.py agent.algorithm=sac agent.hidden=[256,256] agent.learn_alpha=false
"""
import hydra

from airl_torchrl.experiment import job_config
from airl_torchrl.imitation import train_imitation


@hydra.main(config_path="pkg://airl_torchrl.configs", config_name="dac", version_base="1.3")
def main(cfg):
    train_imitation(job_config(cfg))


if __name__ == "__main__":
    main()
