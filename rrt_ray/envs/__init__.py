"""Environments whose hidden state can be read and restored (the tree needs to branch from any node).

The plug-in API (README, "Plugging in another env"): the `RestorableEnv` protocol, the adapter base
class `GymnasiumRestorable`, and `register(EnvSpec(...))`; or the restore hooks on the env class.
"""

from rrt_ray.envs.protocol import BatchedEnv, BatchStep, GymnasiumRestorable, RestorableEnv, StepResult
from rrt_ray.envs.registry import EnvSpec, get_spec, make_env, register, registered_ids

__all__ = ["RestorableEnv", "StepResult", "BatchStep", "BatchedEnv", "GymnasiumRestorable", "EnvSpec", "get_spec", "make_env", "register",
           "registered_ids"]
