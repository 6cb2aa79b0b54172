from rrt_ray.learner.network import NumpyQ, QNetwork
from rrt_ray.learner.dqn import DQNLearner

__all__ = ["NumpyQ", "QNetwork", "DQNLearner"]
