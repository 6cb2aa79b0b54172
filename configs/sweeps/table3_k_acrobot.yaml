# Paper Table 3: rollout K in {1, 5, 10, 20, 40} on acrobot, 3 seeds, the paper's hyperparameters.
# (5 seeds where time allows: an Acrobot trial at the paper's sizes took 5-28 min here on 2 cores.)
base: ../acrobot.yaml
arms: [rrt]
seeds: [0, 1, 2]
grid:
  tree.rollout_k: [1, 5, 10, 20, 40]
