# Chapter 5: imitation on env.id with off-policy AIRL, then transfer of the learned reward to
# transfer.env_id (no demonstrations there). Thesis: same hyper-parameters as chapter 3.
defaults:
  - off_policy_airl
  - _self_
env:
  id: PointMazeLeft-v0
transfer:
  env_id: PointMazeRight-v0
  reward: null            # a reward.pt: skip the imitation stage
  policy: null            # an imitation policy.pt (needed for init=imitation with reward given)
  init: scratch           # scratch | imitation
  mcp_train: all          # MCP actor (agent.actor=mcp): all | gating
  reset_gating: false     # the thesis did not load the prior gating function: true
  random_start: false     # thesis 5.3.2: start from states an expert of the target env reaches
  random_start_max_steps: 100
  start_policy: null      # default: the shipped expert of transfer.env_id
  agent: {}               # agent overrides for the transfer stage: +transfer.agent.lr=3e-4
  trainer:                # transfer-stage overrides of `trainer` (null: as in `trainer`);
    schedule: step        # more with +transfer.trainer.KEY=VALUE
    total_steps: null
    warmup_steps: null
    collector: direct     # the learned reward is a TorchRL env transform: the lean stepper
                          # (make_env's transforms only) would step it as direct anyway
seeds: [0]
logger:
  group: transfer
run_dir: runs/transfer/${env.id}-to-${transfer.env_id}
