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
# The imitation stage takes the settings that got every seed round PointMazeLeft's barrier in
# docs/results_ch3.md ("Reset to demonstration states"): half of the training episodes start
# at a demonstration state, the generator's target entropy is 0, and the generator and D read
# expert-normalised states. With the plain defaults, 15,000 steps left 2 of 3 seeds behind the
# barrier (docs/quickstart.md).
agent:
  fused_optimizer: true
  target_entropy: 0.0
  obs_norm: expert
discriminator:
  normalize_obs: true
demos:
  start_prob: 0.5
trainer:
  total_steps: 30000
  warmup_steps: 3000
  eval_every: 2500
  eval_episodes: 10
  collector: lean  # the Collector's transitions, the gymnasium env stepped directly (docs/performance.md)
  save_buffer: false
transfer:
  agent:             # the transfer stage: SAC with its defaults on the frozen r_psi
    target_entropy: auto
    obs_norm: null
  trainer:
    total_steps: 15000
    warmup_steps: 3000
logger:
  group: quickstart
run_dir: runs/quickstart/${now:%Y%m%d-%H%M%S}
