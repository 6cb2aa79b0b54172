# Paper Tables 1-2 on CartPole: sample budgets (tree size N; the baselines' pools and env steps follow N).
base: ../cartpole.yaml
arms: [rrt, fixed_buffer, dqn, rllib_dqn]
seeds: [0, 1, 2, 3, 4]
grid:
  tree.n_samples: [250, 500, 1000, 2000]
