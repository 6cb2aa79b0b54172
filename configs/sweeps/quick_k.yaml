# Quick K sweep (Table 3 in miniature): K in {1, 5, 20}, 2 seeds, CartPole, beside both DQN baselines.
# ~10 trials; a few minutes on 2 cores.
base: ../cartpole_quick.yaml
arms: [rrt, dqn, rllib_dqn]
seeds: [0, 1]
grid:
  tree.rollout_k: [1, 5, 20]
set:
  eval.episodes: 20
