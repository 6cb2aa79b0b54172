# The demo (`make demo`, `rrt-ray demo`), not a run config: three arms on CartPole-v1 at one budget, one table.
# The best recipe's rrt arm (configs/best/cartpole.yaml: a guide-free classic RRT forest, every action of each
# expanded state, an offline double DQN with clipped targets) beside the paper's quick protocol (a guide, the
# cosine metric; configs/cartpole_quick.yaml with a 4,000-step guide pool so its guide pool + tree = 5,000) and
# online dqn (best/cartpole's own dqn arm, the same learner settings), each at 5,000 env steps, every phase counted.
# Seed 3 is fixed. It is one seed, not the median: on seed 0 the two tie (rrt 499.3, dqn 500.0); over seeds 0-4
# the medians are rrt 498.9, dqn 386.4 (README, docs/reproduction.md).
name: demo
out_dir: results
seed: 3
env_steps: 5000
entries:
  - label: rrt (best recipe)
    config: best/cartpole
    arm: rrt
  - label: rrt (paper's quick protocol)
    config: cartpole_quick
    arm: rrt
    set: {guide.pool_size: 4000}
  - label: dqn
    config: best/cartpole
    arm: dqn
