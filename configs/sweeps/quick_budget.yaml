# Quick budgets sweep: CartPole, two budgets, 2 seeds, every arm.
base: ../cartpole_quick.yaml
arms: [rrt, fixed_buffer, dqn, rllib_dqn]
seeds: [0, 1]
grid:
  tree.n_samples: [500, 1000]
set:
  eval.episodes: 20
