# Best rrt configuration found for MountainCar-v0 (issue 7), beside dqn and rllib_dqn at the same env-step
# budget: 50,000 env steps per arm, every phase counted. Chosen on the validation seeds of seed 0 among
# the candidates in docs/reproduction.md; reported on the test seeds over seeds 0-4.
# The tree: classic RRT (euclidean_state) with no guide, expand: all, K = 5. The learner: offline double
# DQN on observations scaled onto [-1, 1] (network.input_norm), targets clipped to [-1/(1-gamma), 0],
# 6,000 updates, evaluated every 200 updates so validation can pick the snapshot.
run:
  name: mountaincar_best
  seed: 0
  arms: [rrt, dqn, rllib_dqn, sb3_dqn]
env:
  id: MountainCar-v0
network:
  hidden: [256, 256]
  input_norm: obs_bounds
learner:
  lr: 1.0e-3
  gamma: 0.99
  batch_size: 1024
  updates: 6000
  target_update_every: 10
  loss: mse
  double_q: true
  clip_targets: true
  eval_every: 200
guide:
  pool_size: 0
tree:
  n_samples: 50000
  rollout_k: 5
  metric: euclidean_state
  target: uniform_state
  expand: all
baselines:
  dqn_env_steps: 50000
eval:
  episodes: 100
  validation_episodes: 50
