# The paper's protocol on Acrobot-v1 with the public code's hyperparameters (shared/REFERENCE.md),
# on Gymnasium's standard rewards and time limits. To reproduce the public code's training
# setup as well, add: --set env.reward_shaping=public_code --set env.max_episode_steps=<cap>
# (caps: CartPole 200, Acrobot 1000, MountainCar 200). Evaluation stays standard either way.
run:
  name: acrobot_paper
  seed: 0
  arms: [rrt, fixed_buffer, dqn]
env:
  id: Acrobot-v1
network:
  hidden: [256, 256]
  activation: relu
learner:
  lr: 1.0e-3
  gamma: 0.999
  batch_size: 10000
  updates: 1000
  target_update_every: 10
  loss: mse
  eval_every: 100
  # the paper's learner over-extrapolates (Q past 1e6 on CartPole): reproduce it to the end, marked in the summary
  on_divergence: warn
guide:
  pool_size: 100000
tree:
  n_samples: 10000
  rollout_k: 5
  temperature: 1.0
  metric: cosine_softmax_q
  target: uniform_state
eval:
  episodes: 100
