# The README's main job: off-policy AIRL on PointMazeLeft-v0 from the shipped demonstrations,
# then the learned reward transferred to PointMazeRight-v0 and SAC retrained with it; a table
# and a plot at the end. Budgets sized for <= 15 minutes on 2 CPU cores, setup included
# (docs/quickstart.md has the measured figures). smoke=true: a few hundred steps (CI).
defaults:
  - transfer
  - _self_
smoke: false
seeds: [0]
threads: 2          # torch intra-op threads: both cores of a 2-core machine
agent:
  fused_optimizer: true
trainer:
  total_steps: 15000
  warmup_steps: 3000
  eval_every: 2500
  eval_episodes: 10
  collector: lean  # the Collector's transitions, the gymnasium env stepped directly (docs/performance.md)
  save_buffer: false
transfer:
  trainer:
    total_steps: 15000
    warmup_steps: 3000
logger:
  group: quickstart
run_dir: runs/quickstart/${now:%Y%m%d-%H%M%S}
