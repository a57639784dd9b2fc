# Off-policy AIRL (thesis chapter 3, Algorithm 1): AIRL discriminator, SAC generator, absorbing
# states, gradient penalty. Every default is airl_torchrl.configs.ImitationRunConfig's (the
# thesis' settings: Adam 1e-3 for every network, the actor every second critic update, T
# discriminator then T generator updates after each episode; --cfg job prints them all).
defaults:
  - imitation_schema
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
logger:
  group: off_policy_airl
run_dir: runs/off_policy_airl/${env.id}
hydra:
  run:
    dir: ${run_dir}
  sweep:                  # multirun: each job's run_dir is its folder ${hydra.sweep.dir}/<job number>
    dir: runs/multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
