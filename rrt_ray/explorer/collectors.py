"""The baselines' collectors: uniformly random policy episodes, and epsilon-greedy episodes.

Both keep their episode running across `grow` calls, reset with seeds drawn below the
evaluation seeds, and count every env step.
"""

from __future__ import annotations

import numpy as np

from rrt_ray.envs import make_env
from rrt_ray.explorer.ids import id_base
from rrt_ray.learner.numpy_q import NumpyQ, Weights
from rrt_ray.learner.threads import blas_pinned
from rrt_ray.types import Transitions


class _EpisodeCollector:
    def __init__(self, *, env_cfg, seed, reset_seed_limit: int = 1_000_000, activation: str = "relu",
                 weights: Weights | None = None, version: int = 0):
        self.env = make_env(env_cfg)
        self.rng = np.random.default_rng(seed)
        self.reset_seed_limit = reset_seed_limit
        self.activation = activation
        self.version = version
        self.q = NumpyQ(weights, activation) if weights is not None else None
        self._state = None
        self._obs = None
        self._elapsed = 0
        self.env_steps = 0
        self.episodes = 0
        self.episode_returns: list[float] = []
        self._return = 0.0
        # state ids: a random 31-bit namespace per collector, a running count below it
        self._id_base = id_base(seed)
        self._ids = 0
        self._state_id = 0

    def set_weights(self, version: int, weights: Weights) -> None:
        self.version = int(version)
        self.q = NumpyQ(weights, self.activation)

    def _act(self) -> int:
        raise NotImplementedError

    def grow(self, n: int) -> Transitions:
        with blas_pinned():  # numpy's BLAS at one thread for the Q forwards; torch's threads untouched
            return self._grow(n)

    def _grow(self, n: int) -> Transitions:
        env = self.env
        obs = np.zeros((n, env.obs_dim), np.float32)
        next_obs = np.zeros_like(obs)
        action = np.zeros(n, np.int64)
        reward = np.zeros(n, np.float32)
        term = np.zeros(n, bool)
        trunc = np.zeros(n, bool)
        node = np.zeros(n, np.int64)
        parent = np.zeros(n, np.int64)
        for i in range(n):
            if self._state is None:
                self._state, self._obs = env.reset(int(self.rng.integers(0, self.reset_seed_limit)))
                self._elapsed, self._return = 0, 0.0
                self._state_id, self._ids = self._ids, self._ids + 1
            a = self._act()
            res = env.step_from(self._state, self._elapsed, a)
            obs[i], action[i], reward[i], next_obs[i] = self._obs, a, res.reward, res.obs
            term[i], trunc[i] = res.terminated, res.truncated
            parent[i], node[i] = self._id_base + self._state_id, self._id_base + self._ids
            self._state_id, self._ids = self._ids, self._ids + 1
            self._return += res.reward
            self._state, self._obs, self._elapsed = res.state, res.obs, self._elapsed + 1
            if res.terminated or res.truncated:
                self.episodes += 1
                self.episode_returns.append(self._return)
                self._state = None
        self.env_steps += n
        return Transitions(obs, action, reward, next_obs, term, trunc, np.full(n, self.version, np.int32), node, parent)

    def stats(self) -> dict[str, float]:
        recent = self.episode_returns[-20:]
        return {
            "explorer/env_steps": float(self.env_steps),
            "explorer/episodes": float(self.episodes),
            "explorer/train_return_mean": float(np.mean(recent)) if recent else float("nan"),
        }

    def get_state(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "state": self._state, "obs": self._obs,
                "elapsed": self._elapsed, "env_steps": self.env_steps, "episodes": self.episodes,
                "returns": list(self.episode_returns), "ret": self._return, "ids": (self._ids, self._state_id)}

    def set_state(self, s: dict) -> None:
        self.rng.bit_generator.state = s["rng"]
        self._state, self._obs, self._elapsed = s["state"], s["obs"], s["elapsed"]
        self.env_steps, self.episodes = s["env_steps"], s["episodes"]
        self.episode_returns, self._return = list(s["returns"]), s["ret"]
        self._ids, self._state_id = s["ids"]


class RandomWalkCollector(_EpisodeCollector):
    """Uniformly random policy: the fixed_buffer arm's pool and the guide's training data."""

    def _act(self) -> int:
        return int(self.rng.integers(self.env.n_actions))


class EpsilonGreedyCollector(_EpisodeCollector):
    """Standard DQN exploration with a linearly decaying epsilon (set by the driver)."""

    def __init__(self, *, epsilon: float = 1.0, **kw):
        super().__init__(**kw)
        self.epsilon = epsilon

    def set_epsilon(self, epsilon: float) -> None:
        self.epsilon = float(epsilon)

    def _act(self) -> int:
        if self.q is None or self.rng.random() < self.epsilon:
            return int(self.rng.integers(self.env.n_actions))
        return int(self.q(self._obs[None])[0].argmax())
