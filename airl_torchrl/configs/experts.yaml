# Expert training and demonstration collection (thesis section 3.3.1): SAC with a learned
# temperature (fixed 0.2: agent.learn_alpha=false), 10 seeds x 1e6 steps, 50 trajectories from
# the 5 best. Every default is airl_torchrl.configs.ExpertsRunConfig's (--cfg job prints them
# all); this file sets what the recipe changes. The shipped experts used shorter budgets on a
# 2-core CPU (docs/results/chapter3.md has their commands).
defaults:
  - experts_schema
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
logger:
  group: experts
run_dir: runs/experts/${env.id}
hydra:
  run:
    dir: ${run_dir}
  sweep:                  # multirun: each job's run_dir is its folder ${hydra.sweep.dir}/<job number>
    dir: runs/multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
