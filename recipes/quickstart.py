"""The README's main job: off-policy AIRL on PointMazeLeft-v0 -> learned reward -> SAC on
PointMazeRight-v0 with it; prints a results table and writes a plot (docs/quickstart.md).

    python recipes/quickstart.py               # about 8 minutes on 2 CPU cores
    python recipes/quickstart.py smoke=true    # a few hundred steps: checks the pipeline
"""
from airl_torchrl.cli import hydra_main
from airl_torchrl.quickstart import run_quickstart

main = hydra_main(config_name="quickstart", run=run_quickstart)  # a hydra app: -m, --cfg job, ... work

if __name__ == "__main__":
    main()
