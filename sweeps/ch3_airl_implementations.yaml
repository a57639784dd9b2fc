# Chapter 3, section 3.2.3: the four generator rewards of off-policy AIRL (implementation 1:
# r_psi(s, a) in f, reward f - log pi; 2: r_psi(s), f - log pi; 3: r_psi(s, a); 4: r_psi(s)) on
# PointMazeLeft-v0, 3 seeds each, 40,000 env steps.
#   WANDB_MODE=online wandb sweep sweeps/ch3_airl_implementations.yaml
# Without a server:
#   python recipes/ch3_off_policy_airl.py -m discriminator.implementation=1,2,3,4 'seeds=[0],[1],[2]' trainer.total_steps=40000 trainer.warmup_steps=5000
program: recipes/ch3_off_policy_airl.py
name: ch3_airl_implementations
project: airl_torchrl
method: grid
metric:
  name: eval/return
  goal: maximize
parameters:
  env.id:
    value: PointMazeLeft-v0
  discriminator.implementation:
    values: [1, 2, 3, 4]
  seeds:
    values: [[0], [1], [2]]
  trainer.total_steps:
    value: 40000
  trainer.warmup_steps:
    value: 5000
  trainer.progress:
    value: false
  run_dir:
    value: runs/sweeps/ch3_airl_implementations/${oc.env:WANDB_RUN_ID}
command:
  - ${env}
  - python
  - ${program}
  - ${args_no_hyphens}
