# Quick CartPole protocol: the paper's three phases in < 5 minutes on 2 cores (an entry of `make demo`).
# Paper values except where noted; see configs/cartpole.yaml for the paper's run.
run:
  name: cartpole_quick
  seed: 0
  arms: [rrt, fixed_buffer, dqn]
env:
  id: CartPole-v1
learner:
  lr: 1.0e-3
  gamma: 0.99          # paper: 0.999
  batch_size: 256      # paper: 1000
  updates: 1000
  target_update_every: 10
  eval_every: 100
guide:
  pool_size: 5000
tree:
  n_samples: 1000
  rollout_k: 5
  # paper: tau = 1. At tau = 1 the guide's softmax is sharp, each tree node tries mostly the guide's
  # action, and the fresh learner (offline, no counterfactual actions) scores ~9 here (measured,
  # seed 0). A flatter rollout policy keeps the tree's actions diverse; the public code got the same
  # effect by accident (softmax applied twice).
  temperature: 20.0
eval:
  episodes: 100
