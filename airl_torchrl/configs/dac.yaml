# DAC (thesis 3.1, 3.3.2): binary discriminator 2 x 100 tanh, TD3 generator 400-300 (or SAC:
# agent.algorithm=sac agent.hidden=[256,256]), absorbing states, gradient penalty, one
# discriminator and one generator update per env step. Adam 1e-3 for every network.
defaults:
  - off_policy_airl
  - _self_
agent:
  algorithm: td3
  hidden: [400, 300]
discriminator:
  method: dac
trainer:
  schedule: step
logger:
  group: dac
run_dir: runs/dac/${env.id}
