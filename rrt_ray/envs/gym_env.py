"""Any restorable env as a plain Gymnasium env with the adapter's own observation (for outside learners).

    env = AdapterEnv("MiniGrid-DoorKey-5x5-v0")        # Box(obs_dim) observations, Discrete actions
    obs, _ = env.reset(seed=1_000_000)

MiniGrid's own `gym.make` gives a partial 7x7 dict view; a baseline (RLlib's or Stable-Baselines3's DQN) that
should see what our arms see, the state fully observed, steps this instead. Rewards, termination and the time
limit are the adapter's, which equal Gymnasium's (tests/unit/test_minigrid.py, test_sparse_envs.py).
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np

from rrt_ray.envs.registry import make_env


class AdapterEnv(gym.Env):
    def __init__(self, env_id: str, max_episode_steps: int | None = None):
        # make_env reads these EnvConfig fields (rrt_ray.config comes after envs in the import order)
        self.adapter = make_env(SimpleNamespace(id=env_id, max_episode_steps=max_episode_steps, reward_shaping="none",
                                                state_low=None, state_high=None))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self.adapter.obs_dim,), dtype=np.float32)
        space = getattr(self.adapter.env, "observation_space", None)
        if isinstance(space, gym.spaces.Box) and space.shape == (self.adapter.obs_dim,):
            self.observation_space = gym.spaces.Box(space.low, space.high, dtype=np.float32)
        self.action_space = gym.spaces.Discrete(self.adapter.n_actions)
        self._state, self._elapsed = None, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:  # no seed given: draw one from the env's generator, below eval.seed_base
            seed = int(self.np_random.integers(0, 1_000_000))
        self._state, obs = self.adapter.reset(int(seed))
        self._elapsed = 0
        return obs, {}

    def step(self, action):
        res = self.adapter.step_from(self._state, self._elapsed, int(action))
        self._state, self._elapsed = res.state, self._elapsed + 1
        return res.obs, res.reward, res.terminated, res.truncated, {}
