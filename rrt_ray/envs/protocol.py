"""What the tree needs from an environment, and the Gymnasium-backed implementation of it."""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np


class StepResult(NamedTuple):
    state: np.ndarray  # next hidden state, float64
    obs: np.ndarray  # next observation, float32
    reward: float  # training reward (shaped when shaping is on)
    terminated: bool
    truncated: bool


@runtime_checkable
class RestorableEnv(Protocol):
    """An env the tree can branch from: read a hidden state, restore it, observe it, bound it."""

    n_actions: int
    obs_dim: int
    state_dim: int
    max_episode_steps: int
    state_low: np.ndarray
    state_high: np.ndarray

    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Start an episode; return (hidden state, observation)."""

    def step_from(self, state: np.ndarray, elapsed_steps: int, action: int) -> StepResult:
        """Restore `state` at `elapsed_steps` into the env, take `action`, report the result."""

    def observe(self, state: np.ndarray) -> np.ndarray:
        """The observation the env would emit in hidden state `state`."""


class GymnasiumRestorable:
    """A Gymnasium classic-control env driven through its own (unwrapped) dynamics.

    The time limit is applied here from the restored step count (Gymnasium's TimeLimit wrapper
    cannot be restored), so `truncated` matches `gym.make(id)` exactly. Subclasses say how the
    hidden state is written, read and observed, and what the public code's reward shaping was.
    """

    id: str = ""
    state_dim: int = 0
    default_low: tuple[float, ...] = ()
    default_high: tuple[float, ...] = ()

    def __init__(
        self,
        max_episode_steps: int | None = None,
        reward_shaping: str = "none",
        state_low=None,
        state_high=None,
    ):
        wrapped = gym.make(self.id)
        self.env = wrapped.unwrapped
        self.max_episode_steps = int(max_episode_steps or wrapped.spec.max_episode_steps)
        self.n_actions = int(self.env.action_space.n)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.state_low = np.asarray(state_low if state_low is not None else self.default_low, np.float64)
        self.state_high = np.asarray(state_high if state_high is not None else self.default_high, np.float64)
        if reward_shaping not in ("none", "public_code"):
            raise ValueError(f"env.reward_shaping={reward_shaping!r}: allowed none, public_code")
        self.reward_shaping = reward_shaping
        self._shape = reward_shaping == "public_code"
        self._step = self.env.step

    # -- per-env hooks -------------------------------------------------------------------------
    def _write_state(self, state: np.ndarray) -> None:
        self.env.state = state

    def _read_state(self) -> np.ndarray:
        return np.asarray(self.env.state, dtype=np.float64)

    def shaping_bonus(self, next_state: np.ndarray) -> float:
        raise NotImplementedError(f"env.reward_shaping='public_code' is not defined for {self.id}")

    # -- protocol ------------------------------------------------------------------------------
    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        obs, _ = self.env.reset(seed=int(seed))
        return self._read_state(), np.asarray(obs, np.float32)

    def step_from(self, state: np.ndarray, elapsed_steps: int, action: int) -> StepResult:
        self._write_state(state)
        obs, reward, terminated, _, _ = self._step(int(action))
        next_state = self._read_state()
        if self._shape:
            reward += self.shaping_bonus(next_state)
        truncated = (elapsed_steps + 1 >= self.max_episode_steps) and not terminated
        return StepResult(next_state, obs, float(reward), bool(terminated), bool(truncated))

    def observe(self, state: np.ndarray) -> np.ndarray:
        self._write_state(np.asarray(state, np.float64))
        return np.asarray(self.env._get_obs() if hasattr(self.env, "_get_obs") else self.env._get_ob(), np.float32)

    def sample_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.state_low, self.state_high, size=(n, self.state_dim))

    def observe_many(self, states: np.ndarray) -> np.ndarray:
        return np.stack([self.observe(s) for s in states]) if len(states) else np.zeros((0, self.obs_dim), np.float32)


class CartPole(GymnasiumRestorable):
    id = "CartPole-v1"
    state_dim = 4
    # the public code's bounds: x ±2.4, x' ±10, theta ±0.2095 (the failure angle), theta' ±10
    default_low = (-2.4, -10.0, -0.2095, -10.0)
    default_high = (2.4, 10.0, 0.2095, 10.0)

    def _write_state(self, state):
        self.env.state = state
        self.env.steps_beyond_terminated = None  # the restored state is a live one

    def observe(self, state):
        return np.asarray(state, np.float32)


class MountainCar(GymnasiumRestorable):
    id = "MountainCar-v0"
    state_dim = 2
    default_low = (-1.2, -0.07)
    default_high = (0.6, 0.07)

    def _write_state(self, state):
        self.env.state = (state[0], state[1])  # the env keeps a tuple of float64s

    def _read_state(self):
        pos, vel = self.env.state
        return np.array((pos, vel), np.float64)

    def observe(self, state):
        return np.asarray(state, np.float32)

    def shaping_bonus(self, next_state):
        # public code: +10 * (g * height + v^2 / 2), not potential-based
        pos, vel = next_state
        return 10.0 * (self.env.gravity * self.env._height(pos) + 0.5 * vel * vel)


class Acrobot(GymnasiumRestorable):
    id = "Acrobot-v1"
    state_dim = 4
    default_low = (-3.15, -3.15, -12.566, -28.274)
    default_high = (3.15, 3.15, 12.566, 28.274)

    def observe(self, state):
        self.env.state = np.asarray(state, np.float64)
        return self.env._get_ob()

    def shaping_bonus(self, next_state):
        # public code: +0.01 * tip height
        return 0.01 * float(-np.cos(next_state[0]) - np.cos(next_state[0] + next_state[1]))


class RestorableWrapper(GymnasiumRestorable):
    """Plug-in path for any Gymnasium env whose unwrapped class offers
    `get_state()`, `set_state(state)`, `observe_state(state)` and `state_bounds` (low, high)."""

    required = ("get_state", "set_state", "observe_state", "state_bounds")

    def __init__(self, env_id: str, **kw):
        self.id = env_id
        probe = gym.make(env_id).unwrapped
        missing = [name for name in self.required if not hasattr(probe, name)]
        if missing:
            raise TypeError(
                f"env.id={env_id!r} cannot restore state: its env class {type(probe).__name__} lacks "
                f"{', '.join(missing)} (see README, 'Plugging in another env')"
            )
        low, high = probe.state_bounds
        self.state_dim = len(low)
        self.default_low, self.default_high = tuple(low), tuple(high)
        super().__init__(**kw)

    def _write_state(self, state):
        self.env.set_state(state)

    def _read_state(self):
        return np.asarray(self.env.get_state(), np.float64)

    def observe(self, state):
        return np.asarray(self.env.observe_state(state), np.float32)
