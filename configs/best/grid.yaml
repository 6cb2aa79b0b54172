# The recipe for grid worlds whose every reset draws a new layout (MiniGrid FourRooms): best/default's forest,
# with a learner that acts in layouts it never grew a forest in,
#   rrt-ray run best/grid --set env.id=MiniGrid-FourRooms-v0 --set run.env_steps=100000
# Three changes to best/default, each measured on seeds 0-1 (docs/learning.md item 14):
# - network.input_features: egocentric: the network sees the grid centred on the agent and turned to face one way
#   (the whole-grid planes: no MLP acts in an unseen layout even from exact labels, item 12);
# - learner.target: graph: the forest's exhausted layouts give exact values, and the TD half of best/default's max
#   ratchets Q up to 15-40 where no return exceeds 1 (every evaluation then scored 0);
# - learner.margin_weight: 1, learner.margin_ties: true: a large-margin loss on the graph's best actions of each
#   goal-path state (every tied one alike) ranks the actions, which regressing the values does not (the one-step gap
#   is ~1 % of a value); the forest policy's episode memory then charges learner.margin per repeat of an
#   (observation, action), so a loop is left at once.
# FourRooms 100k, seeds 0 / 1: test success 0.79 / 0.77 (0.63 / 0.63 with one action per state, no ties; the view
# alone under best/default's learner: 0.00 at every evaluation from update 800). Needs a grid observation (the
# MiniGrid ids); DoorKey keeps best/default (it meets its bars there, and this recipe was not validated on it).
run:
  name: grid
  seed: 0
  arms: [rrt, dqn, sb3_dqn]
  env_steps: 100000
env:
  id: MiniGrid-FourRooms-v0
network:
  hidden: [256, 256]
  input_features: egocentric
learner:
  lr: 1.0e-3
  gamma: 0.99
  batch_size: 1024
  target_update_every: 10
  loss: mse
  double_q: true
  clip_targets: true
  target: graph
  tree_leaf: lower_bound
  margin_weight: 1.0
  margin_ties: true
guide:
  pool_size: 0
tree:
  rollout_k: 5
  metric: euclidean_state
  target: uniform_state
  expand: all
  revisits: skip
eval:
  episodes: 100
  validation_episodes: 50
  forest_policy: true
