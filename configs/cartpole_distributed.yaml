# The quick CartPole protocol (configs/cartpole_quick.yaml) with distributed collection:
# 2 explorer actors on 2 cores. Each actor grows its own forest from its own root with its own
# seed (spawned from run.seed); the forest budget N is split exactly (500 + 500), and the guide's
# random-walk pool too. With RAY_ADDRESS set the run attaches to that cluster instead.
run:
  name: cartpole_distributed
  seed: 0
  arms: [rrt, fixed_buffer, dqn]
  mode: paper
env:
  id: CartPole-v1
learner:
  lr: 1.0e-3
  gamma: 0.99          # paper: 0.999
  batch_size: 256      # paper: 1000
  updates: 1000
  # paper: 10. Measured with [64, 64] nets at 2 actors: 10 left the fresh learner at 9.4 in 4 of
  # 4 seeds (the forests of two 500-node trees), 100 learnt in 3 of 3 (best 117-184)
  target_update_every: 100
  eval_every: 100
guide:
  pool_size: 5000
tree:
  n_samples: 1000
  rollout_k: 5
  temperature: 20.0    # see cartpole_quick.yaml
eval:
  episodes: 100
explorer:
  num_actors: 2
  cpus_per_actor: 1.0
  grow_chunk: 250      # per actor and call
  max_restarts: 3
