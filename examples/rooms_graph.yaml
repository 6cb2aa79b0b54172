# The rooms plug-in env (examples/rooms_env.py) learnt by the network alone from the forest's graph values, with
# random Fourier features on its inputs: a smooth MLP on a low-dimensional grid position cannot draw the walls
# (spectral bias), and the features let it. Run from the repository:
#   PYTHONPATH=$PWD/examples rrt-ray run examples/rooms_graph.yaml
# Measured (2 shared cores, seeds 0 / 1, the validation-selected snapshot's test success): rrt 1.0 / 1.0 with
# these features, 0.2 / 0.7 with --set network.input_features=none; dqn (the same features, online) 1.0 / 0.0.
run:
  name: rooms_graph
  arms: [rrt, dqn]
env:
  id: rooms_env:Rooms-v0
network:
  hidden: [64, 64]
  input_norm: obs_bounds
  input_features: fourier
  fourier_scale: 3.0
learner:
  gamma: 0.95
  batch_size: 128
  updates: 1000
  eval_every: 250
  double_q: true
  target: td_graph_bound
guide:
  pool_size: 0
tree:
  metric: euclidean_state
  n_samples: 2000
  rollout_k: 10
  expand: all
baselines:
  dqn_env_steps: 2000
eval:
  episodes: 20
  validation_episodes: 20
