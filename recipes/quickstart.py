"""The README's main job: off-policy AIRL on PointMazeLeft-v0 -> learned reward -> SAC on
PointMazeRight-v0 with it; prints a results table and writes a plot (docs/quickstart.md).

    python recipes/quickstart.py               # about 6-7 minutes on 2 CPU cores
    python recipes/quickstart.py smoke=true    # a few hundred steps: checks the pipeline
"""
import hydra

from airl_torchrl.experiment import job_config
from airl_torchrl.quickstart import run_quickstart


@hydra.main(config_path="pkg://airl_torchrl.configs", config_name="quickstart", version_base="1.3")
def main(cfg):
    run_quickstart(job_config(cfg))


if __name__ == "__main__":
    main()
