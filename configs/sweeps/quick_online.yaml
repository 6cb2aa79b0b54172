# Quick online vs paper: CartPole, 2 seeds.
base: ../cartpole_online.yaml
arms: [rrt, rrt_online]
seeds: [0, 1]
set:
  eval.episodes: 20
