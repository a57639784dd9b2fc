# Chapter 4: DDPG vs DR-DDPG (advantage, q_only) and TD3 vs DR-TD3, with the TD3 paper's [37]
# hyper-parameters: actor/critic 400-300 ReLU, Adam 1e-3, batch 100, tau 0.005, exploration
# noise 0.1, target policy noise 0.2 clipped at 0.5, policy delay 2 (TD3), 10^4 random steps.
# DR networks R_hat, Q_hat, V_hat: 400-400-300 ReLU (thesis 4.4). Every other default is
# airl_torchrl.configs.VariantsRunConfig's.
defaults:
  - variants_schema
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
env:
  id: InvertedPendulum-v5
agent:
  algorithm: td3
  lr: 1.0e-3
  hidden: [400, 300]
  actor_every: 2
trainer:
  batch_size: 100
  eval_critic: true  # also the critic's error against Monte-Carlo returns (4.4's question)
seeds: [0, 1, 2, 3, 4]
# name -> agent overrides; every variant runs every seed
variants:
  td3: {algorithm: td3, actor_every: 2, doubly_robust: null}
  dr_td3_advantage: {algorithm: td3, actor_every: 2, doubly_robust: advantage}
  dr_td3_q_only: {algorithm: td3, actor_every: 2, doubly_robust: q_only}
  ddpg: {algorithm: ddpg, actor_every: 1, doubly_robust: null}
  dr_ddpg_advantage: {algorithm: ddpg, actor_every: 1, doubly_robust: advantage}
  dr_ddpg_q_only: {algorithm: ddpg, actor_every: 1, doubly_robust: q_only}
logger:
  group: doubly_robust
run_dir: runs/doubly_robust/${env.id}
hydra:
  run:
    dir: ${run_dir}
  sweep:                  # multirun: each job's run_dir is its folder ${hydra.sweep.dir}/<job number>
    dir: runs/multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
