# Online RRT-RL with the winning recipe (the paper's §6; the design card's Q-synced forests): the forests grow
# in state space as best/default's do (euclidean_state, expand: all, revisits: skip), while the learner trains on
# them; each rollout from an expanded node follows softmax(Q/tau) of the learner's last synced weights (a share
# tree.uniform_share of rollouts ignores it), and the learner's targets are best/default's graph values,
# rebuilt over everything collected once the buffer grew by a quarter (TD for the newest transitions).
#   rrt-ray run best/online --set env.id=my_mod:MyEnv-v0 --set run.env_steps=20000 [--set explorer.num_actors=2]
# run.env_steps is the one budget (every env step counted); learner.updates is spread evenly over it.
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
  uniform_share: 0.5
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
