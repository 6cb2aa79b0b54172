"""Restorable envs by Gymnasium id, with what the evaluator needs to know about each.

An env id may carry its module, Gymnasium's own `module:EnvId` form (`rooms_env:Rooms-v0`):
`get_spec` imports the module first, in whatever process it runs (the driver, every explorer
actor, every Tune trial, a submitted job), so the module's `gymnasium.register(...)` and
`rrt_ray.envs.register(...)` calls happen wherever an env is built.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym

from rrt_ray.envs.protocol import (Acrobot, CartPole, GymnasiumRestorable, MountainCar, RestorableWrapper,
                                   check_adapter_class, gymnasium_spec, overrides)
from rrt_ray.envs.sparse import KeyDoor, PointMaze
from rrt_ray.errors import ConfigError

IMPORTABLE = "it must be importable in every process: installed, or on PYTHONPATH / the Ray job's working_dir"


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
    layouts: bool = False
    """each reset seed draws its own layout (walls, objects: MiniGrid), so a policy must generalise across layouts
    and run.env_steps spreads the forest's roots over many of them (config.ROOT_STEPS)"""
    grid_observation: bool = False
    """the observation is 0/1 planes over a square grid with the agent's own plane and a direction one-hot (the env
    gives its layout as `grid_spec`): network.input_features egocentric can view it"""


_REGISTRY: dict[str, EnvSpec] = {}


def register(spec: EnvSpec) -> None:
    """Register another restorable env (see README, 'Plugging in another env')."""
    _REGISTRY[spec.id] = spec


register(EnvSpec("CartPole-v1", CartPole, 4, 475.0, False, deterministic=True, reward_range=(1.0, 1.0)))
register(EnvSpec("Acrobot-v1", Acrobot, 4, -100.0, True, deterministic=True, reward_range=(-1.0, 0.0)))
register(EnvSpec("MountainCar-v0", MountainCar, 2, -110.0, True, deterministic=True, reward_range=(-1.0, -1.0)))
# sparse tasks of our own (rrt_ray/envs/sparse.py). PointMaze: the optimum over its start box is -52..-68 (BFS;
# -54..-67, mean -60.7, on 40 test seeds), so a mean of -80 needs about 9 in 10 episodes at the goal.
# KeyDoor: the return is the success rate
register(EnvSpec("SparsePointMaze-v0", PointMaze, 2, -80.0, True, deterministic=True, reward_range=(-1.0, -1.0)))
register(EnvSpec("SparseKeyDoor-v0", KeyDoor, 3, 0.9, True, deterministic=True, reward_range=(0.0, 1.0)))

LAZY = {name: "rrt_ray.envs.minigrid" for name in (
    "MiniGrid-DoorKey-5x5-v0", "MiniGrid-DoorKey-6x6-v0", "MiniGrid-DoorKey-8x8-v0", "MiniGrid-DoorKey-16x16-v0",
    "MiniGrid-FourRooms-v0")}
"""ids whose adapter needs an optional package: its module registers them when one is first asked for"""


def registered_ids() -> list[str]:
    return sorted(set(_REGISTRY) | set(LAZY))


def _register_lazy(name: str, env_id: str) -> None:
    """Import the adapter module of an optional env (MiniGrid): it registers its ids."""
    try:
        importlib.import_module(LAZY[name])
    except ModuleNotFoundError as err:
        if err.name != "minigrid":
            raise
        raise ConfigError(f"env.id={env_id!r}: needs the optional package minigrid: "
                          f"pip install -e \".[minigrid]\"") from None


def split_env_id(env_id: str) -> tuple[str | None, str]:
    """`module:EnvId` -> (module, EnvId); a plain id -> (None, id)."""
    module, sep, name = env_id.rpartition(":")
    return (module, name) if sep and module else (None, env_id)


def import_env_module(env_id: str) -> str:
    """Import the module part of `env_id` (if any); return the id without it."""
    module, name = split_env_id(env_id)
    if module is None:
        return name
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as err:
        if err.name and (module == err.name or module.startswith(err.name + ".")):
            raise ConfigError(f"env.id={env_id!r}: cannot import module {module!r} ({err}); {IMPORTABLE}") from None
        raise ConfigError(f"env.id={env_id!r}: importing module {module!r} failed ({err})") from None
    except Exception as err:  # the user's module itself raised
        raise ConfigError(f"env.id={env_id!r}: importing module {module!r} failed "
                          f"({type(err).__name__}: {err})") from None
    return name


_CHECKED: dict[str, EnvSpec] = {}  # configured env.id (module part included) -> the spec checked for it


def get_spec(env_id: str) -> EnvSpec:
    """The spec of `env_id` (a registered id, a Gymnasium id whose env class has the restore hooks,
    or either as `module:EnvId`), checked; a one-line ConfigError naming what is missing otherwise."""
    module, _ = split_env_id(env_id)
    name = import_env_module(env_id)
    if name not in _REGISTRY and name in LAZY:
        _register_lazy(name, env_id)
    spec = _REGISTRY.get(name)
    if spec is not None:
        if _CHECKED.get(env_id) is not spec:
            _check_registered(spec, env_id)
            _CHECKED[env_id] = spec
        return spec
    if name in gym.registry:
        return _hooks_spec(env_id, name)
    if module is not None:
        raise ConfigError(f"env.id={env_id!r}: module {module!r} registers no env {name!r}, neither with "
                          f"Gymnasium (gymnasium.register) nor with rrt_ray (rrt_ray.envs.register)")
    raise ConfigError(f"env.id={env_id!r}: unknown env (restorable: {', '.join(registered_ids())}; a plug-in "
                      f"env is named 'module:EnvId' so that every process imports its module)")


def _check_registered(spec: EnvSpec, env_id: str) -> None:
    """An adapter registered with rrt_ray: its class is complete and Gymnasium knows its id, with a time limit."""
    factory = spec.factory
    if isinstance(factory, type) and issubclass(factory, GymnasiumRestorable):
        check_adapter_class(factory, env_id)
        gymnasium_spec(factory.id, shown=env_id)
        if factory.state_dim != spec.state_dim:
            raise ConfigError(f"env.id={env_id!r}: EnvSpec.state_dim={spec.state_dim} but adapter "
                              f"{factory.__name__}.state_dim={factory.state_dim}")


def _hooks_spec(env_id: str, name: str) -> EnvSpec:
    """A Gymnasium env we have no adapter for: usable only if its class offers the restore hooks.

    Read off the env class too: `solved_threshold` (default: Gymnasium's reward_threshold, else
    never solved), `goal_on_termination` (default True) and `deterministic` (default False)."""
    try:
        probe = RestorableWrapper(name)
    except ConfigError as err:
        raise ConfigError(str(err).replace(f"env.id={name!r}", f"env.id={env_id!r}", 1)) from None
    except Exception as err:  # the env itself failed to build
        raise ConfigError(f"env.id={env_id!r}: could not be built ({type(err).__name__}: {err})") from None
    threshold = getattr(probe.env, "solved_threshold", None)
    if threshold is None:
        threshold = gym.spec(name).reward_threshold
    spec = EnvSpec(
        name,
        lambda **kw: RestorableWrapper(name, **kw),
        probe.state_dim,
        float("inf") if threshold is None else float(threshold),
        bool(getattr(probe.env, "goal_on_termination", True)),
        bool(getattr(probe.env, "deterministic", False)),
    )
    register(spec)
    return spec


def shapes(spec: EnvSpec) -> bool:
    """True when the env's adapter defines the public code's reward shaping (env.reward_shaping)."""
    f = spec.factory
    return isinstance(f, type) and issubclass(f, GymnasiumRestorable) and overrides(f, "shaping_bonus")


def make_env(env_cfg) -> GymnasiumRestorable:
    """Build the training env from an `EnvConfig` (its module imported first, when env.id names one)."""
    spec = get_spec(env_cfg.id)
    try:
        return spec.factory(
            max_episode_steps=env_cfg.max_episode_steps,
            reward_shaping=env_cfg.reward_shaping,
            state_low=env_cfg.state_low,
            state_high=env_cfg.state_high,
        )
    except ConfigError as err:
        raise ConfigError(_shown(str(err), spec.id, env_cfg.id)) from None
    except Exception as err:  # the adapter or the env itself failed to build
        raise ConfigError(f"env.id={env_cfg.id!r}: could not be built ({type(err).__name__}: {err})") from None


def _shown(message: str, name: str, env_id: str) -> str:
    """An adapter's message names its bare Gymnasium id; say the configured env.id instead."""
    return message.replace(f"env.id={name!r}", f"env.id={env_id!r}", 1) if name != env_id else message


def q_bounds(spec: EnvSpec, gamma: float, reward_shaping: str) -> tuple[float, float] | None:
    """Returns an episodic task's rewards allow: min(0, r_min)/(1-gamma) .. max(0, r_max)/(1-gamma)."""
    if spec.reward_range is None or reward_shaping != "none" or gamma >= 1.0:
        return None
    lo, hi = spec.reward_range
    return min(0.0, lo) / (1.0 - gamma), max(0.0, hi) / (1.0 - gamma)
