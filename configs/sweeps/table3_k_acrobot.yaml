# Paper Table 3: rollout K in {1, 5, 10, 20, 40} on acrobot, 5 seeds, the paper's hyperparameters.
base: ../acrobot.yaml
arms: [rrt]
seeds: [0, 1, 2, 3, 4]
grid:
  tree.rollout_k: [1, 5, 10, 20, 40]
