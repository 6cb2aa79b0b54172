# Online RRT-RL on CartPole (the paper's §6 future work): one learner guides its own forest as it
# learns; no separately trained guide. Every env step counts: warmup_steps + tree.n_samples = 5,000.
# Inline by default (num_actors 0); `--set explorer.num_actors=2` runs the same loop on 2 Ray actors.
# Measured, seeds 0-4, 100-episode evaluator every 250 updates: best eval 393.9 ± 76.1 (final
# 309.0 ± 97.3), >= 475 in 1 of 5 (seed 2: 499.7); 2 actors 375.0 ± 93.2, 1 of 5 (seed 4: 497.5
# at 3,800 steps). The same learner as the dqn arm (epsilon-greedy, 5,000 steps): 268.6 ± 46.1.
# What stops the other seeds: their greedy policy keeps the pole up and lets the cart drift off
# the track (20 of 20 episodes end at |x| > 2.4 after ~220-300 steps), though 37-42 % of the
# buffer's states have |x| > 1: the data covers it, the learner does not yet value it.
run:
  name: cartpole_online
  seed: 0
  arms: [rrt]
  mode: online
env:
  id: CartPole-v1
network:
  hidden: [64, 64]       # paper: [256, 256]; [256, 256] measured no better here and 3x slower
learner:
  lr: 1.0e-3
  gamma: 0.995           # paper: 0.999; the greedy policy's failures are slow cart drifts (measured), a longer horizon sees them
  batch_size: 128
  updates: 5000          # = updates_per_sample x 5,000 env steps
  target_update_every: 100   # paper: 10 (unstable with these small budgets, measured)
  eval_every: 250
tree:
  n_samples: 4800
  # Long rollouts that follow the learner's softmax policy (tau = 1, the paper's value), branched
  # from the node nearest a random state: the learner's best trajectories get extended and
  # branched. Measured (5 seeds, 20-episode evals): K=5/tau=20/cosine best 158-374 and falling
  # after ~1k steps; K=200/tau=1/euclidean_state best 265-500.
  rollout_k: 200
  temperature: 1.0
  metric: euclidean_state
eval:
  episodes: 100
explorer:
  num_actors: 0
  warmup_steps: 200
  updates_per_sample: 1.0
  sync_every: 50
  grow_chunk: 50
