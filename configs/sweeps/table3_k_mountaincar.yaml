# Paper Table 3: rollout K in {1, 5, 10, 20, 40} on mountaincar, 3 seeds (5 where time
# allows), the paper's hyperparameters.
base: ../mountaincar.yaml
arms: [rrt]
seeds: [0, 1, 2]
grid:
  tree.rollout_k: [1, 5, 10, 20, 40]
