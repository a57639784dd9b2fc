# Slurm (hydra-submitit-launcher, in the `sweeps` extra): one Slurm job per multirun job.
#   python recipes/ch3_off_policy_airl.py -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#       seeds=[0],[1],[2],[3],[4]
# Every value of submitit's SlurmQueueConf can be overridden (hydra.launcher.KEY=VALUE).
defaults:
  - submitit_slurm
  - _self_
timeout_min: 1440      # 24 h; raise for 1M-step runs
cpus_per_task: 2
mem_gb: 8
tasks_per_node: 1
nodes: 1
