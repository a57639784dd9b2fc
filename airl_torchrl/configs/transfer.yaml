# Chapter 5: imitation on env.id with off-policy AIRL, then transfer of the learned reward to
# transfer.env_id (no demonstrations there). The imitation stage is chapter 3's (the defaults
# of airl_torchrl.configs.TransferRunConfig); the transfer stage trains SAC per env step.
defaults:
  - transfer_schema
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
logger:
  group: transfer
run_dir: runs/transfer/${env.id}-to-${transfer.env_id}
hydra:
  run:
    dir: ${run_dir}
  sweep:                  # multirun: each job's run_dir is its folder ${hydra.sweep.dir}/<job number>
    dir: runs/multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
