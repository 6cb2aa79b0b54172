"""Environments whose hidden state can be read and restored (the tree needs to branch from any node)."""

from rrt_ray.envs.protocol import RestorableEnv, StepResult
from rrt_ray.envs.registry import EnvSpec, get_spec, make_env, register, registered_ids

__all__ = ["RestorableEnv", "StepResult", "EnvSpec", "get_spec", "make_env", "register", "registered_ids"]
