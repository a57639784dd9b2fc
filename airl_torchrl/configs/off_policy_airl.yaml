# Off-policy AIRL (thesis chapter 3, Algorithm 1): AIRL discriminator, SAC generator,
# absorbing states, gradient penalty. Thesis: Adam 1e-3 for every network, actor updated every
# second critic update (3.2.2), evaluation every 5000 steps over 10 episodes.
defaults:
  - override hydra/launcher: local   # multirun (-m): local parallel processes; or slurm, basic
  - _self_
env:
  id: PointMazeLeft-v0
  device: cpu
absorbing: true
agent:
  algorithm: sac
  gamma: 0.99
  lr: 1.0e-3
  tau: 0.005
  hidden: [256, 256]
  activation: relu
  alpha: 0.2
  learn_alpha: true       # the thesis reuses each expert's temperature setting (Table 3.1)
  alpha_lr: 1.0e-3
  target_entropy: auto    # -|A|; a number keeps the generator wider (docs/results_ch3.md)
  min_alpha: null         # a floor for the learned temperature
  target_entropy_final: null   # with target_entropy_anneal=[begin, end] generator updates: a
  target_entropy_anneal: null  # linear schedule from target_entropy to this (auto = -|A|)
  lr_final: null          # with lr_anneal=[begin, end] generator updates: a linear schedule of
  lr_anneal: null         # the actor's and critics' lr from lr to this
  actor_every: 2
  loss_function: l2
  obs_norm: null          # expert: actor and critics read (s - mean) / std of the expert's states
  obs_loc: null           # (or give obs_loc and obs_scale lists); docs/results_ch3.md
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
discriminator:
  method: airl
  implementation: null    # or 1-4 of section 3.2.3 (a preset that overrides the next two)
  reward_input: state     # g = r_psi(s): with reward_net below, implementation 4 (the default)
  generator_reward: reward_net
  hidden: [100, 100]      # not stated for AIRL in the thesis: DAC's 2 x 100 tanh
  activation: tanh
  lr: 1.0e-3
  gp_weight: 10.0
  batch_size: 256
  policy_window: null     # D's policy samples from the last N transitions (null: all, the thesis); docs/results_ch3.md
  normalize_obs: false    # AIRL: g, h and the gradient penalty on expert-normalised states; docs/results_ch3.md
  max_updates: null       # freeze D after this many updates (null: train it throughout)
  compile: false          # torch.compile D's forward + backward, and the generator's relabeling (docs/performance.md)
  backward: manual        # manual (D's gradients written out, autograd's to float rounding; docs/performance.md) | autograd
demos:
  path: null              # default: the shipped demonstrations of env.id
  n_trajectories: null    # default: all
  start_prob: 0.0         # share of training episodes started from a demonstration state (docs/chapter3.md)
trainer:
  total_steps: 1000000
  warmup_steps: 10000
  batch_size: 256
  buffer_size: 1000000
  utd_ratio: 1.0
  schedule: episode       # Algorithm 1: after each episode, T discriminator then T generator updates
  eval_every: 5000
  eval_episodes: 10
  checkpoint_every: null
  log_every: 1000
  frames_per_batch: 1
  collector: lean        # lean (the gymnasium env stepped directly, make_env's transforms written out: direct's transitions, ~0.5 ms less per step; other envs: as direct) | direct (step the TorchRL env in the loop: the Collector's transitions, 1.1x faster) | torchrl (a TorchRL Collector)
  store: update_keys     # update_keys (the buffer keeps what the losses and D read) | all (every key of a transition)
  buffer: lean           # lean (TorchRL's buffer, its one-transition add and uniform sample by leaf: the same storage and draws, ~0.5 ms less per step on a 2-core CPU) | torchrl; D's expert buffer is of the same kind
  progress: true
  save_buffer: true     # checkpoints carry the replay buffer (needed to resume)
seeds: [0]
logger:
  wandb: true
  project: airl_torchrl
  group: off_policy_airl
threads: 1
overwrite: false
resume: false          # continue a killed run from its last checkpoint (same run_dir)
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
