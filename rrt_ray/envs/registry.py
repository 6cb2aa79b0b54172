"""Restorable envs by Gymnasium id, with what the evaluator needs to know about each."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym

from rrt_ray.envs.protocol import Acrobot, CartPole, GymnasiumRestorable, MountainCar, RestorableWrapper
from rrt_ray.errors import ConfigError


@dataclass(frozen=True)
class EnvSpec:
    id: str
    factory: Callable[..., GymnasiumRestorable]
    state_dim: int
    solved_threshold: float
    """Gymnasium's "solved" mean return"""
    goal_on_termination: bool
    """True when termination means success (MountainCar, Acrobot), False when it means failure (CartPole)"""
    deterministic: bool = False
    """the same state and action always give the same next state and reward (tree returns need it)"""
    reward_range: tuple[float, float] | None = None
    """(lowest, highest) standard per-step reward; gives the learner's Q bounds"""


_REGISTRY: dict[str, EnvSpec] = {}


def register(spec: EnvSpec) -> None:
    """Register another restorable env (see README, 'Plugging in another env')."""
    _REGISTRY[spec.id] = spec


register(EnvSpec("CartPole-v1", CartPole, 4, 475.0, False, deterministic=True, reward_range=(1.0, 1.0)))
register(EnvSpec("Acrobot-v1", Acrobot, 4, -100.0, True, deterministic=True, reward_range=(-1.0, 0.0)))
register(EnvSpec("MountainCar-v0", MountainCar, 2, -110.0, True, deterministic=True, reward_range=(-1.0, -1.0)))


def registered_ids() -> list[str]:
    return sorted(_REGISTRY)


def get_spec(env_id: str) -> EnvSpec:
    if env_id in _REGISTRY:
        return _REGISTRY[env_id]
    if env_id not in gym.registry:
        raise ConfigError(f"env.id={env_id!r}: unknown env (restorable: {', '.join(registered_ids())})")
    # a Gymnasium env we have no adapter for: usable only if it offers the restore hooks itself
    try:
        probe = RestorableWrapper(env_id)
    except TypeError as err:
        raise ConfigError(str(err)) from None
    except Exception as err:  # the env itself failed to build
        raise ConfigError(f"env.id={env_id!r}: could not be built ({err})") from None
    spec = EnvSpec(
        env_id,
        lambda **kw: RestorableWrapper(env_id, **kw),
        probe.state_dim,
        float(getattr(probe.env, "solved_threshold", float("inf"))),
        bool(getattr(probe.env, "goal_on_termination", True)),
        bool(getattr(probe.env, "deterministic", False)),
    )
    register(spec)
    return spec


def make_env(env_cfg) -> GymnasiumRestorable:
    """Build the training env from an `EnvConfig`."""
    spec = get_spec(env_cfg.id)
    return spec.factory(
        max_episode_steps=env_cfg.max_episode_steps,
        reward_shaping=env_cfg.reward_shaping,
        state_low=env_cfg.state_low,
        state_high=env_cfg.state_high,
    )


def q_bounds(spec: EnvSpec, gamma: float, reward_shaping: str) -> tuple[float, float] | None:
    """Returns an episodic task's rewards allow: min(0, r_min)/(1-gamma) .. max(0, r_max)/(1-gamma)."""
    if spec.reward_range is None or reward_shaping != "none" or gamma >= 1.0:
        return None
    lo, hi = spec.reward_range
    return min(0.0, lo) / (1.0 - gamma), max(0.0, hi) / (1.0 - gamma)
