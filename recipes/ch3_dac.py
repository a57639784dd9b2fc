"""DAC (thesis 3.1, 3.3.2) with a TD3 generator, or SAC with agent overrides:

    python recipes/ch3_dac.py env.id=Hopper-v5 demos.n_trajectories=4
    python recipes/ch3_dac.py agent.algorithm=sac agent.hidden=[256,256] agent.learn_alpha=false
"""
from airl_torchrl.cli import hydra_main
from airl_torchrl.imitation import train_imitation

main = hydra_main(config_name="dac", run=train_imitation)  # a hydra app: -m, --cfg job, ... work

if __name__ == "__main__":
    main()
