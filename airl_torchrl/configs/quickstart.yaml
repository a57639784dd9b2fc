# The README's main job: off-policy AIRL on PointMazeLeft-v0 from the shipped demonstrations,
# then the learned reward transferred to PointMazeRight-v0 and SAC retrained with it; a table
# and a plot at the end. Budgets sized for <= 10 minutes on 2 CPU cores, setup included
# (docs/quickstart.md has the measured figures and the seeds that reach the right maze's
# expert at them). smoke=true: a few hundred steps (CI).
defaults:
  - quickstart_schema
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
threads: 2          # torch intra-op threads: both cores of a 2-core machine
trainer:
  total_steps: 30000
  warmup_steps: 3000
  eval_every: 2500
  save_buffer: false
# two options the thesis did not have, both named in the report (docs/quickstart.md, why):
# D's policy half scored with the log pi of the policy that collected each transition, and the
# transfer SAC's inputs normalised by the source demonstrations' state mean and std
discriminator:
  behaviour_log_prob: true
transfer:
  agent:
    obs_norm: expert
  trainer:
    total_steps: 30000
    warmup_steps: 3000
logger:
  group: quickstart
run_dir: runs/quickstart/${now:%Y%m%d-%H%M%S}
hydra:
  run:
    dir: ${run_dir}
  sweep:                  # multirun: each job's run_dir is its folder ${hydra.sweep.dir}/<job number>
    dir: runs/multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
