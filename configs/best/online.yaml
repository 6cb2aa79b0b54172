# Online RRT-RL with the winning recipe (the paper's §6; the design card's Q-synced forests): the forests grow
# in state space as best/default's do (euclidean_state, expand: all, revisits: skip), while the learner trains on
# them; each rollout from an expanded node follows softmax(Q/tau) of the learner's last synced weights (a share
# tree.uniform_share of rollouts ignores it), and the learner's targets are best/default's graph values,
# rebuilt over everything collected once the buffer grew by a quarter (TD for the newest transitions).
#   rrt-ray run best/online --set env.id=my_mod:MyEnv-v0 --set run.env_steps=20000 [--set explorer.num_actors=2]
# run.env_steps is the one budget (every env step counted); learner.updates is spread evenly over it.
# Chosen on seeds 0-1 (selected test mean; offline best/default: Acrobot -82.1 / -79.3, MountainCar -102.6 / -99.7):
#   uniform_share 0:   Acrobot -86.9 / -89.7, MountainCar -101.8 / -118.3, SparseKeyDoor success 1.0 / 1.0
#   uniform_share 0.5: Acrobot -89.3 / -81.8, MountainCar -116.9 / -125.5, SparseKeyDoor 1.0 / 1.0
#   half the updates after the budget instead of all during it: share 0 -82.5 / -82.1, -125.9 / -102.1;
#   share 0.5 -83.0 / -92.1, -100.9 / -130.4 (within the seeds' spread: the even split stays, one knob fewer)
run:
  name: online
  seed: 0
  arms: [rrt]
  mode: online
  env_steps: 20000
env:
  id: Acrobot-v1
network:
  hidden: [256, 256]
  input_norm: obs_bounds
learner:
  lr: 1.0e-3
  gamma: 0.99
  batch_size: 1024
  target_update_every: 10
  loss: mse
  double_q: true
  clip_targets: true
  target: td_graph_bound
  tree_leaf: lower_bound
guide:
  pool_size: 0
tree:
  rollout_k: 5
  temperature: 1.0
  uniform_share: 0.0      # 3 of 4 pairings above favour the fully guided rollouts
  metric: euclidean_state
  target: uniform_state
  expand: all
  revisits: skip
eval:
  episodes: 100
  validation_episodes: 50
  forest_policy: true
explorer:
  num_actors: 0
  warmup_steps: 0
  updates_per_sample: null
  sync_every: 50
  grow_chunk: 250
