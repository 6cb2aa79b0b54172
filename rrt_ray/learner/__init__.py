"""The learner: the Q-network (torch), its numpy twin, DQN updates, graph targets.

The names below load on first use: a process that only acts (an explorer actor, a saved policy) imports
`rrt_ray.learner.numpy_q` or `threads` and never torch.
"""

import importlib

_WHERE = {"NumpyQ": "numpy_q", "QNetwork": "network", "DQNLearner": "dqn"}

__all__ = list(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"rrt_ray.learner.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'rrt_ray.learner' has no attribute {name!r}")
