# Chapter 5: transfer of the shipped PointMazeLeft-v0 reward to PointMazeRight-v0 (no
# demonstrations there): SAC or SAC-MCP (8 primitives) from scratch, with and without random
# start states (5.3.2), 5 seeds, 40,000 env steps.
#   WANDB_MODE=online wandb sweep sweeps/ch5_transfer.yaml
# Without a server:
#   python recipes/ch5_transfer.py -m transfer.reward=airl_torchrl/artifacts/rewards/PointMazeLeft-v0.pt agent.actor=gaussian,mcp transfer.random_start=false,true 'seeds=[0],[1],[2],[3],[4]' trainer.total_steps=40000 trainer.warmup_steps=5000
program: recipes/ch5_transfer.py
name: ch5_transfer
project: airl_torchrl
method: grid
metric:
  name: eval/return
  goal: maximize
parameters:
  transfer.reward:
    value: airl_torchrl/artifacts/rewards/PointMazeLeft-v0.pt
  transfer.env_id:
    value: PointMazeRight-v0
  agent.actor:
    values: [gaussian, mcp]
  transfer.random_start:
    values: [false, true]
  seeds:
    values: [[0], [1], [2], [3], [4]]
  trainer.total_steps:
    value: 40000
  trainer.warmup_steps:
    value: 5000
  trainer.progress:
    value: false
  run_dir:
    value: runs/sweeps/ch5_transfer/${oc.env:WANDB_RUN_ID}
command:
  - ${env}
  - python
  - ${program}
  - ${args_no_hyphens}
