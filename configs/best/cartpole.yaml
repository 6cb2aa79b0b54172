# Best rrt configuration found for CartPole-v1 (issue 7), beside dqn and rllib_dqn at the same env-step
# budget: 5,000 env steps per arm, every phase counted. Chosen on the validation seeds of seed 0 among
# the candidates in docs/reproduction.md; reported on the test seeds over seeds 0-4.
# The tree: classic RRT (euclidean_state) from the reset state with no guide (so every env step is the
# tree's own), every untried action of each expanded node tried (expand: all), random ties broken
# uniformly. The learner: offline double DQN with Huber loss and targets clipped to [0, 1/(1-gamma)].
run:
  name: cartpole_best
  seed: 0
  arms: [rrt, dqn, rllib_dqn, sb3_dqn]
env:
  id: CartPole-v1
network:
  hidden: [64, 64]
learner:
  lr: 3.0e-3
  gamma: 0.995
  batch_size: 256
  updates: 3000
  target_update_every: 10
  loss: huber
  double_q: true
  clip_targets: true
  eval_every: 150
guide:
  pool_size: 0
tree:
  n_samples: 5000
  rollout_k: 5
  metric: euclidean_state
  target: uniform_state
  expand: all
baselines:
  dqn_env_steps: 5000
eval:
  episodes: 100
  validation_episodes: 50
