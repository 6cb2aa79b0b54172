"""The env RLlib's DQN samples, built from our EnvConfig: a Gymnasium id, or a registered creator."""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.envs.registry import import_env_module, split_env_id


def rllib_env(cfg: Config) -> tuple[str, dict]:
    """RLlib's env: the Gymnasium id (plus our time limit), or a registered creator.

    A creator is registered (under a name of ours) when the training reward is shaped, and for a plug-in
    env named `module:EnvId`: RLlib would read an id with a dot in it as a class path, and the creator
    imports the module in whichever process RLlib builds the env in (its env runners, a Tune trial).
    """
    e = cfg.env
    kwargs = {"max_episode_steps": e.max_episode_steps} if e.max_episode_steps else {}
    module, _ = split_env_id(e.id)
    if e.reward_shaping == "none" and module is None:
        return e.id, kwargs
    from ray.tune.registry import register_env

    name = f"rrt_ray/{e.id}/{e.reward_shaping}/{e.max_episode_steps}"
    register_env(name, functools.partial(_make_gym_env, env_cfg=e.model_dump(), kwargs=kwargs))
    return name, {}


def _make_gym_env(_ctx, *, env_cfg: dict, kwargs: dict) -> gym.Env:
    """The Gymnasium env RLlib samples, built in RLlib's process: the module part of env.id imported first."""
    env = gym.make(import_env_module(env_cfg["id"]), **kwargs)
    return PublicCodeShaping(env, env_cfg) if env_cfg["reward_shaping"] != "none" else env


class PublicCodeShaping(gym.Wrapper):
    """Adds our adapter's shaping bonus (env.reward_shaping) to a plain Gymnasium env's reward."""

    def __init__(self, env: gym.Env, env_cfg: dict):
        from rrt_ray.config import EnvConfig

        super().__init__(env)
        self.adapter = make_env(EnvConfig(**env_cfg))

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        state = np.asarray(self.env.unwrapped.state, np.float64)
        return obs, reward + self.adapter.shaping_bonus(state), terminated, truncated, info
