# The recipe for an env no one tuned for: set only the env and the budget,
#   rrt-ray run best/default --set env.id=my_mod:MyEnv-v0 --set run.env_steps=20000
# run.env_steps is one budget for every arm, every phase counted; the sizes that scale with it (tree.n_samples,
# the baselines' env steps, learner.updates, learner.eval_every) are derived by the rule --print-config shows.
# The tree: classic RRT (euclidean_state, no guide, so every env step is the tree's), every untried action of
# each expanded node tried (expand: all), K = 5; a state the forest already holds is not expanded again
# (revisits: skip; in a grid world the forest then exhausts a layout and resets into new ones). Where each reset
# draws its own layout (MiniGrid), run.env_steps also spreads the roots: one per 6,250 tree steps, so a 100k forest
# grows in 16 layouts instead of exhausting 2 (DoorKey-8x8 seeds 0-1: validation 1.00 / 0.98 against 0.68 / 0.84). The learner:
# offline double DQN on inputs scaled by the observation bounds, with graph-value targets: the forest's
# coinciding states merged into a graph, value iteration over its edges with untried actions at the lowest
# return the rewards allow, max with TD (optimality tightening). No margin loss on the forest's goal paths
# (learner.margin_weight stays 0: on seeds 0-1 it cost MountainCar's validation means -113.0 / -110.7 against
# -103.8 / -100.7 without it, and Acrobot was no better with it; docs/learning.md). Each evaluation also
# scores the forest policy (the graph's values at the observation's vertex, the network's elsewhere); the
# validation seeds pick the snapshot, network or forest. Graph values need a deterministic env (others are refused).
# Two learners on the one forest (learner.restarts: 2), each its own init and minibatches, the validation seeds
# choosing among both: on one MountainCar forest the network's training randomness alone moves the selected test
# mean from -99 to -120, and a second draw lifted MountainCar seeds 5 and 8 from -118.6 to -102.1 and -103.9
# (seeds 0-1 unchanged; docs/learning.md item 18). It costs a second learner.updates, trained side by side with the
# first on a Ray task of its own CPU (learner.parallel_restarts; item 19); the grid rule keeps one.
# Where the observation is a grid (the MiniGrid ids), run.on_grid_observation replaces seven keys (--print-config
# lists them; docs/learning.md items 12-15): the network sees the grid centred on the agent and turned to face one
# way (the whole-grid planes: no MLP acts in a FourRooms layout it never saw, even from exact labels); graph targets
# alone (the TD half of the max ratchets Q up to 15-40 where no return exceeds 1); a large-margin loss on the
# graph's best actions, every tied one alike (regressing values does not rank actions whose gap is ~1 % of a
# value), whose margin the episode memory also charges per repeat; and the actions the adapter declares can never
# change a state (tree.inert_actions: declared) are tried at 1 node in 8 (4 of FourRooms' 7 actions change
# nothing: the forest then grows in 28 layouts instead of 16), every other action at every node (a rule learnt
# from the forest instead skipped DoorKey's door toggle before it first opened a door: docs/learning.md item 16);
# one learner (the forest policy is what these tasks select, and a second learner would double 15-minute runs).
# Seeds 0-1 (validation), test success: FourRooms 0.93 / 0.91, DoorKey-8x8 0.96 / 1.00, DoorKey-5x5 1.00 / 1.00.
run:
  name: default
  seed: 0
  arms: [rrt, dqn, sb3_dqn]
  env_steps: 20000
  on_grid_observation:
    network: {input_features: egocentric, input_norm: none}
    learner: {target: graph, margin_weight: 1.0, margin_ties: true, restarts: 1}
    tree: {inert_try_rate: 0.125}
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
  restarts: 2
  target: td_graph_bound
  tree_leaf: lower_bound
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
