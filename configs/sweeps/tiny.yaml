# A sweep small enough for CI and for the `ray job submit` test: two K values, one seed, two arms.
base: ../cartpole_quick.yaml
arms: [rrt, dqn]
seeds: [0]
grid:
  tree.rollout_k: [1, 5]
set:
  learner.updates: 30
  learner.eval_every: 15
  learner.batch_size: 32
  guide.pool_size: 300
  tree.n_samples: 120
  eval.episodes: 3
  network.hidden: [32]
