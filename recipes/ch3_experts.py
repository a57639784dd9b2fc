"""Train SAC/TD3/DDPG experts for several seeds, keep the best and collect demonstrations
(thesis section 3.3.1, Table 3.1).

    python recipes/ch3_experts.py env.id=PointMazeLeft-v0 seeds=[0,1,2] experts.n_best=1 \
        trainer.total_steps=50000 trainer.warmup_steps=5000
    python recipes/ch3_experts.py agent.algorithm=td3 agent.lr=1e-3 agent.hidden=[400,300] \
        agent.actor_every=2 trainer.batch_size=100

Every value of airl_torchrl/configs/experts.yaml can be overridden on the command line.
"""
from airl_torchrl.cli import hydra_main
from airl_torchrl.experiment import train_experts

main = hydra_main(config_name="experts", run=train_experts)  # a hydra app: -m, --cfg job, ... work

if __name__ == "__main__":
    main()
