# Best rrt configuration found for Acrobot-v1 (issue 7), beside dqn and rllib_dqn at the same env-step
# budget: 20,000 env steps per arm, every phase counted. Chosen on the validation seeds of seed 0 among
# the candidates in docs/reproduction.md; reported on the test seeds over seeds 0-4.
# The tree: classic RRT (euclidean_state) with no guide, expand: all, K = 5. The learner: offline double
# DQN, targets clipped to [-1/(1-gamma), 0].
run:
  name: acrobot_best
  seed: 0
  arms: [rrt, dqn, rllib_dqn, sb3_dqn]
env:
  id: Acrobot-v1
network:
  hidden: [256, 256]
learner:
  lr: 1.0e-3
  gamma: 0.99
  batch_size: 1024
  updates: 2000
  target_update_every: 10
  loss: mse
  double_q: true
  clip_targets: true
  eval_every: 250
guide:
  pool_size: 0
tree:
  n_samples: 20000
  rollout_k: 5
  metric: euclidean_state
  target: uniform_state
  expand: all
baselines:
  dqn_env_steps: 20000
eval:
  episodes: 100
  validation_episodes: 50
