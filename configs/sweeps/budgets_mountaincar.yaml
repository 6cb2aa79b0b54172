# Paper Tables 1-2 on MountainCar: sample budgets.
base: ../mountaincar.yaml
arms: [rrt, fixed_buffer, dqn, rllib_dqn]
seeds: [0, 1, 2, 3, 4]
grid:
  tree.n_samples: [12500, 25000, 50000, 100000]
