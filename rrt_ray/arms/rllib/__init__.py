"""The RLlib arms and their adapters: the only modules of rrt_ray that import RLlib.

    baseline.py  arm rllib_dqn with our settings (to_rllib, the shared train-and-evaluate loop)
    tuned.py     arm rllib_dqn with RLlib's tuned example's settings
    rrt.py       arm rllib_rrt: RLlib's DQN fed by our forest through a custom EnvRunner
    env.py       our env (and its reward shaping) as an RLlib env
    weights.py   RLModule weights <-> our Q network's layout
"""
