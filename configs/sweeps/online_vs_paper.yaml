# Online mode (the learner guides its own forest) vs the paper's three-phase protocol, CartPole, 5 seeds.
base: ../cartpole_online.yaml
arms: [rrt, rrt_online]
seeds: [0, 1, 2, 3, 4]
