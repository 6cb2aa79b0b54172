# Paper Table 3: rollout K in {1, 5, 10, 20, 40} on mountaincar, 3 seeds, the paper's hyperparameters.
# (5 seeds where time allows: not timed here; its batch is 5x and its updates 2x Acrobot's, whose trials took 5-28 min.)
base: ../mountaincar.yaml
arms: [rrt]
seeds: [0, 1, 2]
grid:
  tree.rollout_k: [1, 5, 10, 20, 40]
