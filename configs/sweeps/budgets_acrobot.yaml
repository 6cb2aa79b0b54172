# Paper Tables 1-2 on Acrobot: sample budgets.
base: ../acrobot.yaml
arms: [rrt, fixed_buffer, dqn, rllib_dqn]
seeds: [0, 1, 2, 3, 4]
grid:
  tree.n_samples: [2500, 5000, 10000, 20000]
