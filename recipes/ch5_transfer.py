"""Chapter 5: imitation -> transfer with the learned reward, in one command, or the transfer
stage alone from a given reward artifact.

    python recipes/ch5_transfer.py trainer.total_steps=40000 transfer.trainer.total_steps=40000
    python recipes/ch5_transfer.py transfer.reward=runs/.../reward.pt transfer.policy=runs/.../policy.pt \
        transfer.init=imitation agent.actor=mcp agent.mcp_primitives=8 transfer.mcp_train=gating
    python recipes/ch5_transfer.py transfer.random_start=true     # random start states (5.3.2)
    python recipes/ch5_transfer.py env.id=CustomAnt-v0 transfer.env_id=DisabledAnt-v0
"""
from airl_torchrl.cli import hydra_main
from airl_torchrl.transfer import run_transfer

main = hydra_main(config_name="transfer", run=run_transfer)  # a hydra app: -m, --cfg job, ... work

if __name__ == "__main__":
    main()
