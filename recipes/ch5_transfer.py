"""Chapter 5: imitation -> transfer with the learned reward, in one command, or the transfer
stage alone from a given reward artifact.

    python recipes/ch5_transfer.py trainer.total_steps=40000 transfer.trainer.total_steps=40000
    python recipes/ch5_transfer.py transfer.reward=runs/.../reward.pt transfer.policy=runs/.../policy.pt \
        transfer.init=imitation agent.actor=mcp agent.mcp_primitives=8 transfer.mcp_train=gating
    python recipes/ch5_transfer.py transfer.random_start=true     # random start states (5.3.2)
    python recipes/ch5_transfer.py env.id=CustomAnt-v0 transfer.env_id=DisabledAnt-v0
"""
import hydra

from airl_torchrl.experiment import job_config
from airl_torchrl.transfer import run_transfer


@hydra.main(config_path="pkg://airl_torchrl.configs", config_name="transfer", version_base="1.3")
def main(cfg):
    run_transfer(job_config(cfg))


if __name__ == "__main__":
    main()
