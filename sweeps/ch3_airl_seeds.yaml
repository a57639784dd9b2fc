# Chapter 3: off-policy AIRL on PointMazeLeft-v0 (implementation 4, SAC generator, absorbing
# states), 5 seeds at the 40,000-step budget of docs/results_ch3.md.
#   WANDB_MODE=online wandb sweep sweeps/ch3_airl_seeds.yaml      # needs a W&B server, see docs/sweeps.md
#   WANDB_MODE=online wandb agent ENTITY/PROJECT/SWEEP_ID          # from the repository root
# The same grid without a server, as a local multirun:
#   python recipes/ch3_off_policy_airl.py -m 'seeds=[0],[1],[2],[3],[4]' env.id=PointMazeLeft-v0 trainer.total_steps=40000 trainer.warmup_steps=5000
program: recipes/ch3_off_policy_airl.py
name: ch3_airl_seeds
project: airl_torchrl
method: grid
metric:
  name: eval/return
  goal: maximize
parameters:
  env.id:
    value: PointMazeLeft-v0
  seeds:
    values: [[0], [1], [2], [3], [4]]
  trainer.total_steps:
    value: 40000
  trainer.warmup_steps:
    value: 5000
  trainer.progress:
    value: false
  run_dir:
    value: runs/sweeps/ch3_airl_seeds/${oc.env:WANDB_RUN_ID}
command:
  - ${env}
  - python
  - ${program}
  - ${args_no_hyphens}
