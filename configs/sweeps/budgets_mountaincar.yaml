# Paper Table 2 on MountainCar: sample budgets N in {50k, 100k}, 3 seeds, the paper's hyperparameters.
# (5 seeds where time allows: not timed here; its batch is 5x and its updates 2x Acrobot's, whose trials took 5-28 min.) For
# the public code's conditions add --set env.reward_shaping=public_code --set env.max_episode_steps=200.
base: ../mountaincar.yaml
arms: [rrt, fixed_buffer, dqn]  # the paper's three rows; add rllib_dqn for the RLlib peer
seeds: [0, 1, 2]
grid:
  tree.n_samples: [50000, 100000]
