# Paper Table 3: rollout K in {1, 5, 10, 20, 40} on mountaincar, 3 seeds, the paper's hyperparameters.
# (5 seeds where time allows: at batch 50,000 a trial takes several times an Acrobot one, 5-28 min here.)
base: ../mountaincar.yaml
arms: [rrt]
seeds: [0, 1, 2]
grid:
  tree.rollout_k: [1, 5, 10, 20, 40]
