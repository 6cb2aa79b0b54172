# Paper Table 2 on Acrobot: sample budgets N in {10k, 50k}, 3 seeds, the paper's hyperparameters.
# (5 seeds where time allows: an Acrobot trial at the paper's sizes took 5-28 min here on 2 cores.) For the
# public code's conditions add --set env.reward_shaping=public_code --set env.max_episode_steps=1000.
base: ../acrobot.yaml
arms: [rrt, fixed_buffer, dqn]  # the paper's three rows; add rllib_dqn for the RLlib peer
seeds: [0, 1, 2]
grid:
  tree.n_samples: [10000, 50000]
