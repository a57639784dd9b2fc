# Chapter 4: DDPG and TD3 with and without the doubly-robust critic target (every variant of
# airl_torchrl/configs/doubly_robust.yaml, one per run) on Hopper-v5, 5 seeds, 100,000 env steps.
#   WANDB_MODE=online wandb sweep sweeps/ch4_dr.yaml
# Without a server (all variants in each job, one job per seed):
#   python recipes/ch4_doubly_robust.py -m 'seeds=[0],[1],[2],[3],[4]' env.id=Hopper-v5 trainer.total_steps=100000
program: recipes/ch4_doubly_robust.py
name: ch4_dr
project: airl_torchrl
method: grid
metric:
  name: eval/return
  goal: maximize
parameters:
  env.id:
    value: Hopper-v5
  only:
    values: [[td3], [dr_td3_advantage], [dr_td3_q_only], [ddpg], [dr_ddpg_advantage], [dr_ddpg_q_only]]
  seeds:
    values: [[0], [1], [2], [3], [4]]
  trainer.total_steps:
    value: 100000
  trainer.progress:
    value: false
  run_dir:
    value: runs/sweeps/ch4_dr/${oc.env:WANDB_RUN_ID}
command:
  - ${env}
  - python
  - ${program}
  - ${args_no_hyphens}
