# Paper Table 1 on CartPole: sample budgets N in {1000, 5000, 10000} (the baselines' pools and env steps
# follow N), the paper's three arms plus RLlib's DQN, 5 seeds, the paper's hyperparameters. For the public
# code's own training conditions add --set env.reward_shaping=public_code --set env.max_episode_steps=200.
base: ../cartpole.yaml
arms: [rrt, fixed_buffer, dqn]  # the paper's three rows; add rllib_dqn for the RLlib peer
seeds: [0, 1, 2, 3, 4]
grid:
  tree.n_samples: [1000, 5000, 10000]
