# Expert training and demonstration collection (thesis section 3.3.1).
# The thesis' experts: SAC with learned temperature (fixed 0.2 is `agent.learn_alpha=false`),
# 10 seeds x 1e6 steps, 50 trajectories from the 5 best. Defaults here are that recipe; the
# shipped experts used shorter budgets on a 2-core CPU (see docs/experts.md for the commands).
defaults:
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
env:
  id: PointMazeLeft-v0
  device: cpu
agent:
  algorithm: sac          # sac | td3 | ddpg
  gamma: 0.99
  lr: 3.0e-4              # SAC paper [39]; TD3/DDPG use 1e-3 (TD3 paper [37])
  tau: 0.005
  hidden: [256, 256]      # SAC 256x256; TD3/DDPG 400x300
  activation: relu
  alpha: 0.2              # initial (learned) or fixed temperature
  learn_alpha: true       # target entropy -|A|
  alpha_lr: 3.0e-4
  actor_every: null       # null: the algorithm's own (TD3 2, SAC and DDPG 1)
  policy_noise: 0.2
  noise_clip: 0.5
  exploration_noise: 0.1
  loss_function: l2
  obs_loc: null           # lists: actor and critics read (s - obs_loc) / obs_scale
  obs_scale: null
  actor: gaussian          # gaussian | mcp (chapter 5: k Gaussian primitives, gating)
  mcp_primitives: 8
  mcp_composition: precision  # precision (MCP paper) | thesis (sigma in place of sigma^2)
  # speed levers (docs/performance.md): compile the update, bf16 autocast, fused Adam, SAC loss
  compile: false
  bf16: false
  fused_optimizer: true
  sac_loss: fast           # fast (FastSACLoss: SACLoss' losses, hand-written forward, 1.4x) | torchrl
  backward: manual         # manual (FastSACLoss' hand-derived gradients, autograd's to float rounding; with bf16: bf16 hidden layers) | autograd
  doubly_robust: null      # chapter 4 (DDPG/TD3): advantage | q_only
  dr_hidden: [400, 400, 300]
trainer:
  total_steps: 1000000
  warmup_steps: 10000
  batch_size: 256
  buffer_size: 1000000
  utd_ratio: 1.0
  schedule: step
  eval_every: 5000
  eval_episodes: 10
  checkpoint_every: null
  log_every: 1000
  frames_per_batch: 1
  collector: lean        # lean (the gymnasium env stepped directly, make_env's transforms written out: direct's transitions, ~0.5 ms less per step; other envs: as direct) | direct (step the TorchRL env in the loop: the Collector's transitions, 1.1x faster) | torchrl (a TorchRL Collector)
  store: update_keys     # update_keys (the buffer keeps what the losses read) | all (every key of a transition)
  buffer: lean           # lean (TorchRL's buffer, its one-transition add and uniform sample by leaf: the same storage and draws, ~0.5 ms less per step on a 2-core CPU) | torchrl
  progress: true
  save_buffer: true     # checkpoints carry the replay buffer (needed to resume)
seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
experts:
  n_best: 5
demos:
  n_trajectories: 50
  subsample: 1            # DAC: 4 trajectories subsampled every 20 steps
  deterministic: true
  seed: 12345
  out: null               # default: ${run_dir}/demos
logger:
  wandb: true             # offline unless WANDB_MODE says otherwise
  project: airl_torchrl
  group: experts
threads: 1
overwrite: false
resume: false          # continue a killed run from its last checkpoint (same run_dir)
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
