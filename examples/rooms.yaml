# A plug-in env (examples/rooms_env.py): four rooms, reward 1 only at the far corner. Run from the repository:
#   PYTHONPATH=$PWD/examples rrt-ray run examples/rooms.yaml
run:
  name: rooms
  arms: [rrt, fixed_buffer, dqn]
env:
  id: rooms_env:Rooms-v0   # module:EnvId, the module imported first in every process
network:
  hidden: [64, 64]
learner:
  gamma: 0.95
  batch_size: 128
  updates: 1000
  eval_every: 250
guide:
  pool_size: 0             # classic RRT: no guide, nodes chosen by distance in state space
tree:
  metric: euclidean_state
  n_samples: 2000
  rollout_k: 10
eval:
  episodes: 20
  validation_episodes: 20
