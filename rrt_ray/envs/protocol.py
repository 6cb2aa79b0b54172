"""What the tree needs from an environment, and the Gymnasium-backed implementation of it.

    RestorableEnv        the protocol: every method the tree, the collectors and the evaluator call
    GymnasiumRestorable  the adapter base class for a Gymnasium env (subclass it, then `register` it)
    RestorableWrapper    the hooks route: a Gymnasium env class that restores its own state
    gymnasium_spec       an env's Gymnasium registration, or a ConfigError naming what is missing
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

from rrt_ray.errors import ConfigError


class StepResult(NamedTuple):
    state: np.ndarray  # next hidden state, float64
    obs: np.ndarray  # next observation, float32
    reward: float  # training reward (shaped when shaping is on)
    terminated: bool
    truncated: bool


class BatchStep(NamedTuple):
    """`StepResult` for B states at once (`GymnasiumRestorable.step_many`), one row per state."""

    state: np.ndarray  # (B, state_dim) float64
    obs: np.ndarray  # (B, obs_dim) float32
    reward: np.ndarray  # (B,) float64
    terminated: np.ndarray  # (B,) bool
    truncated: np.ndarray  # (B,) bool


@runtime_checkable
class RestorableEnv(Protocol):
    """An env the tree can branch from: read a hidden state, restore it, observe it, bound it.

    The forest, the collectors and the evaluator use nothing else. States are float64 vectors of
    `state_dim` values; an env must not keep (or change in place) an array it is handed.
    """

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

    def observe_many(self, states: np.ndarray) -> np.ndarray:
        """`observe` for each row of `states` (n, state_dim) -> (n, obs_dim) float32 (random targets)."""

    def sample_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n random hidden states inside (state_low, state_high): the tree's random targets."""


@runtime_checkable
class BatchedEnv(Protocol):
    """Optional: an env that also steps B states at once (GymnasiumRestorable provides both members;
    `batched` is True only where the adapter defines its vectorised dynamics)."""

    batched: bool

    def step_many(self, states: np.ndarray, elapsed_steps: np.ndarray, actions: np.ndarray) -> BatchStep:
        """`step_from` for each row of `states` (B, state_dim), equal to it row by row."""


def grid_spec(channels: int, width: int, height: int, agent: int, wall: int, extras: int,
              view: list[int]) -> np.ndarray:
    """A grid observation's layout, as a grid env gives it (`grid_spec`; network.input_features egocentric reads
    it): `channels` 0/1 planes over width x height cells, flattened [channel, x, y], then the direction one-hot
    (4), then `extras` values; `agent` is the agent's plane, `wall` the plane read beyond the grid, `view` the
    planes the view shows. As an array: [channels, W, H, agent, wall, extras, *view]."""
    if width != height:
        raise ValueError(f"grid observation: the grid must be square (got {width} x {height}): the view turns it")
    return np.array([channels, width, height, agent, wall, extras, *view], np.int64)


def gymnasium_spec(name: str, shown: str | None = None):
    """Gymnasium's registration of `name` (an id without a module part), with its time limit;
    a one-line ConfigError naming `shown` (the configured env.id) and what is missing otherwise."""
    shown = shown or name
    try:
        spec = gym.spec(name)
    except gym.error.Error:
        raise ConfigError(f"env.id={shown!r}: {name!r} is not registered with Gymnasium; the adapter builds it "
                          f"with gym.make, so its module must call gymnasium.register(id={name!r}, "
                          f"entry_point=..., max_episode_steps=N)") from None
    if spec.max_episode_steps is None:
        raise ConfigError(f"env.id={shown!r}: Gymnasium registers {name!r} without max_episode_steps; the tree "
                          f"and the evaluator need its time limit: gymnasium.register(id={name!r}, ..., "
                          f"max_episode_steps=N)")
    return spec


def overrides(cls: type, method: str) -> bool:
    """True when `cls` defines `method` itself rather than inheriting GymnasiumRestorable's."""
    return getattr(cls, method) is not getattr(GymnasiumRestorable, method)


def check_adapter_class(cls: type, shown: str, env_id: str | None = None) -> None:
    """What can be told about an adapter class without building it (config validation runs this)."""
    if not (env_id if env_id is not None else cls.id):
        raise ConfigError(f"env.id={shown!r}: adapter {cls.__name__} sets no `id` (the Gymnasium id it wraps)")
    if not overrides(cls, "observe"):
        raise ConfigError(f"env.id={shown!r}: adapter {cls.__name__} must implement observe(state) (the "
                          f"observation in hidden state `state`; the tree embeds its random targets with it)")


SUPPORTED_SPACES = "a flat Box observation (shape (n,)) and a Discrete action space"


def _space(space) -> str:
    shape = getattr(space, "shape", None)
    return f"{type(space).__name__}{tuple(shape) if shape is not None else ''}"


def _check_spaces(env_id: str, env) -> None:
    """The Q-network is an MLP on one observation vector with one output per action: say so, not a matmul error."""
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        raise ConfigError(f"env.id={env_id!r}: observation space {_space(obs)} is not supported; rrt-ray needs "
                          f"{SUPPORTED_SPACES} (flatten images or dicts in a wrapper)")
    if not isinstance(act, gym.spaces.Discrete):
        raise ConfigError(f"env.id={env_id!r}: action space {_space(act)} is not supported; rrt-ray needs "
                          f"{SUPPORTED_SPACES}")


class GymnasiumRestorable:
    """A Gymnasium env driven through its own (unwrapped) dynamics, from any restored state.

    The time limit is applied here from the restored step count (Gymnasium's TimeLimit wrapper
    cannot be restored), so `truncated` matches `gym.make(id)` exactly. A subclass sets `id` (the
    Gymnasium id), `state_dim`, `default_low`/`default_high` (bounds of the hidden state for random
    targets), implements `observe(state)`, and overrides `_write_state`/`_read_state` when the
    hidden state is not the unwrapped env's `state` attribute; `shaping_bonus` only for
    env.reward_shaping='public_code'. Register it with `rrt_ray.envs.register(EnvSpec(...))`.

    Optional: `_dynamics_many(states, actions) -> (next_states, rewards, terminated)`, the env's own
    step for B states at once in numpy, equal to Gymnasium's. When an adapter defines it, `batched`
    is True and tree.rollout_batch > 1 steps its B rollouts with one `step_many` call; without it
    (or with reward shaping) the tree steps them one at a time. The evaluator always uses `step_from`.

    Optional: `inert_actions`, the actions that by the env's rules can never change its hidden state (a no-op
    such as MiniGrid's done); tree.inert_try_rate then tries those at its rate and every other action always.
    None (the default): not known, the tree learns them (tree.inert_actions).
    """

    id: str = ""
    state_dim: int = 0
    default_low: tuple[float, ...] = ()
    default_high: tuple[float, ...] = ()
    inert_actions: tuple[int, ...] | None = None

    def __init__(
        self,
        max_episode_steps: int | None = None,
        reward_shaping: str = "none",
        state_low=None,
        state_high=None,
    ):
        cls = type(self)
        check_adapter_class(cls, self.id, self.id)
        gymnasium_spec(self.id)
        wrapped = gym.make(self.id)
        self.env = wrapped.unwrapped
        self._adopt(self.env)
        self.max_episode_steps = int(max_episode_steps or wrapped.spec.max_episode_steps)
        _check_spaces(self.id, self.env)
        self.n_actions = int(self.env.action_space.n)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.state_low = np.asarray(state_low if state_low is not None else self.default_low, np.float64)
        self.state_high = np.asarray(state_high if state_high is not None else self.default_high, np.float64)
        if self.state_low.shape != (self.state_dim,) or self.state_high.shape != (self.state_dim,):
            raise ConfigError(f"env.id={self.id!r}: state bounds need {self.state_dim} values each "
                              f"(got {self.state_low.tolist()} .. {self.state_high.tolist()})")
        if reward_shaping not in ("none", "public_code"):
            raise ConfigError(f"env.reward_shaping={reward_shaping!r}: allowed none, public_code")
        if reward_shaping == "public_code" and not overrides(cls, "shaping_bonus"):
            raise ConfigError(f"env.reward_shaping='public_code': not defined for {self.id} "
                              f"(its adapter {cls.__name__} has no shaping_bonus)")
        self.reward_shaping = reward_shaping
        self._shape = reward_shaping == "public_code"
        self._step = self.env.step
        if not overrides(cls, "_read_state") and not hasattr(self.env, "state"):
            raise ConfigError(f"env.id={self.id!r}: {type(self.env).__name__} has no `state` attribute; adapter "
                              f"{cls.__name__} must implement _write_state(state) and _read_state()")
        self._check_shapes()

    def _adopt(self, env) -> None:
        """Read facts off the built env before the rest of __init__ uses them (the hooks route)."""

    def _check_shapes(self) -> None:
        state, obs = self.reset(0)
        if state.shape != (self.state_dim,):
            raise ConfigError(f"env.id={self.id!r}: the hidden state read after reset has shape {state.shape}, "
                              f"expected ({self.state_dim},) (state_dim)")
        seen = np.asarray(self.observe(state), np.float32)
        if seen.shape != obs.shape:
            raise ConfigError(f"env.id={self.id!r}: observe(state) gives shape {seen.shape}, the env's "
                              f"observation has shape {obs.shape}")

    # -- per-env hooks -------------------------------------------------------------------------
    def _write_state(self, state: np.ndarray) -> None:
        self.env.state = np.array(state, dtype=np.float64)  # a copy: never the caller's (the forest's) row

    def _read_state(self) -> np.ndarray:
        return np.array(self.env.state, dtype=np.float64)  # a copy: the env may change its own in place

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
        return StepResult(next_state, np.asarray(obs, np.float32), float(reward), bool(terminated), bool(truncated))

    def observe(self, state: np.ndarray) -> np.ndarray:
        raise ConfigError(f"env.id={self.id!r}: adapter {type(self).__name__} must implement observe(state)")

    @property
    def batched(self) -> bool:
        """True when `step_many` is the env's own vectorised step (else callers step one at a time)."""
        return overrides(type(self), "_dynamics_many") and not self._shape

    def _dynamics_many(self, states: np.ndarray, actions: np.ndarray):
        raise NotImplementedError(f"{type(self).__name__} has no batched dynamics")

    def _observe_batch(self, states: np.ndarray) -> np.ndarray:
        return self.observe_many(states)

    def step_many(self, states: np.ndarray, elapsed_steps: np.ndarray, actions: np.ndarray) -> BatchStep:
        """`step_from` for each row: B states, their step counts and actions (only when `batched`)."""
        states = np.asarray(states, np.float64)
        next_states, reward, terminated = self._dynamics_many(states, np.asarray(actions, np.int64))
        truncated = (np.asarray(elapsed_steps) + 1 >= self.max_episode_steps) & ~terminated
        return BatchStep(next_states, self._observe_batch(next_states), reward, terminated, truncated)

    def sample_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self.state_low, self.state_high, size=(n, self.state_dim))

    def observe_many(self, states: np.ndarray) -> np.ndarray:
        if not len(states):
            return np.zeros((0, self.obs_dim), np.float32)
        return np.stack([np.asarray(self.observe(s), np.float32) for s in states])


class CartPole(GymnasiumRestorable):
    id = "CartPole-v1"
    state_dim = 4
    # the public code's bounds: x ±2.4, x' ±10, theta ±0.2095 (the failure angle), theta' ±10
    default_low = (-2.4, -10.0, -0.2095, -10.0)
    default_high = (2.4, 10.0, 0.2095, 10.0)

    def _write_state(self, state):
        self.env.state = np.array(state, np.float64)
        self.env.steps_beyond_terminated = None  # the restored state is a live one

    def observe(self, state):
        return np.asarray(state, np.float32)

    def _observe_batch(self, states):
        return states.astype(np.float32)

    def _dynamics_many(self, states, actions):
        # gymnasium/envs/classic_control/cartpole.py step(), operation for operation, on columns
        e = self.env
        x, x_dot, theta, theta_dot = states.T
        force = np.where(actions == 1, e.force_mag, -e.force_mag)
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        temp = (force + e.polemass_length * np.square(theta_dot) * sintheta) / e.total_mass
        thetaacc = (e.gravity * sintheta - costheta * temp) / (
            e.length * (4.0 / 3.0 - e.masspole * np.square(costheta) / e.total_mass))
        xacc = temp - e.polemass_length * thetaacc * costheta / e.total_mass
        if e.kinematics_integrator == "euler":
            x = x + e.tau * x_dot
            x_dot = x_dot + e.tau * xacc
            theta = theta + e.tau * theta_dot
            theta_dot = theta_dot + e.tau * thetaacc
        else:
            x_dot = x_dot + e.tau * xacc
            x = x + e.tau * x_dot
            theta_dot = theta_dot + e.tau * thetaacc
            theta = theta + e.tau * theta_dot
        terminated = ((x < -e.x_threshold) | (x > e.x_threshold)
                      | (theta < -e.theta_threshold_radians) | (theta > e.theta_threshold_radians))
        # a restored state is live (steps_beyond_terminated None): 1.0 on every step, the falling one too
        reward = np.where(terminated, -1.0 if e._sutton_barto_reward else 1.0,
                          0.0 if e._sutton_barto_reward else 1.0)
        return np.stack((x, x_dot, theta, theta_dot), axis=1), reward, terminated


class MountainCar(GymnasiumRestorable):
    id = "MountainCar-v0"
    state_dim = 2
    default_low = (-1.2, -0.07)
    default_high = (0.6, 0.07)

    def _write_state(self, state):
        self.env.state = (float(state[0]), float(state[1]))  # the env keeps a tuple of float64s

    def _read_state(self):
        pos, vel = self.env.state
        return np.array((pos, vel), np.float64)

    def observe(self, state):
        return np.asarray(state, np.float32)

    def _observe_batch(self, states):
        return states.astype(np.float32)

    def _dynamics_many(self, states, actions):
        # gymnasium/envs/classic_control/mountain_car.py step(), on columns
        e = self.env
        position, velocity = states[:, 0], states[:, 1]
        velocity = velocity + ((actions - 1) * e.force + np.cos(3 * position) * (-e.gravity))
        velocity = np.clip(velocity, -e.max_speed, e.max_speed)
        position = position + velocity
        position = np.clip(position, e.min_position, e.max_position)
        velocity = np.where((position == e.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= e.goal_position) & (velocity >= e.goal_velocity)
        return np.stack((position, velocity), axis=1), np.full(len(states), -1.0), terminated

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
        # Gymnasium's AcrobotEnv._get_ob, from the state alone
        s = np.asarray(state, np.float64)
        return np.array([np.cos(s[0]), np.sin(s[0]), np.cos(s[1]), np.sin(s[1]), s[2], s[3]], dtype=np.float32)

    def _observe_batch(self, states):
        c, s = np.cos(states[:, :2]), np.sin(states[:, :2])
        return np.stack((c[:, 0], s[:, 0], c[:, 1], s[:, 1], states[:, 2], states[:, 3]), axis=1).astype(np.float32)

    def _dynamics_many(self, states, actions):
        # gymnasium/envs/classic_control/acrobot.py step(): rk4 over _dsdt, wrap, bound, on columns
        e = self.env
        if e.torque_noise_max > 0:  # noise draws from the env's own generator, one state at a time
            raise NotImplementedError("Acrobot with torque noise has no batched dynamics")
        torque = np.asarray(e.AVAIL_TORQUE, np.float64)[actions]
        y0 = np.concatenate((states, torque[:, None]), axis=1)
        dt = e.dt - 0
        dt2 = dt / 2.0
        k1 = self._dsdt_many(y0)
        k2 = self._dsdt_many(y0 + dt2 * k1)
        k3 = self._dsdt_many(y0 + dt2 * k2)
        k4 = self._dsdt_many(y0 + dt * k3)
        ns = (y0 + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4))[:, :4]
        ns[:, 0] = _wrap(ns[:, 0], -np.pi, np.pi)
        ns[:, 1] = _wrap(ns[:, 1], -np.pi, np.pi)
        ns[:, 2] = np.minimum(np.maximum(ns[:, 2], -e.MAX_VEL_1), e.MAX_VEL_1)
        ns[:, 3] = np.minimum(np.maximum(ns[:, 3], -e.MAX_VEL_2), e.MAX_VEL_2)
        terminated = -np.cos(ns[:, 0]) - np.cos(ns[:, 1] + ns[:, 0]) > 1.0
        return ns, np.where(terminated, 0.0, -1.0), terminated

    def _dsdt_many(self, y):
        e = self.env
        m1, m2, l1 = e.LINK_MASS_1, e.LINK_MASS_2, e.LINK_LENGTH_1
        lc1, lc2, I1, I2, g = e.LINK_COM_POS_1, e.LINK_COM_POS_2, e.LINK_MOI, e.LINK_MOI, 9.8
        a = y[:, 4]
        theta1, theta2, dtheta1, dtheta2 = y[:, 0], y[:, 1], y[:, 2], y[:, 3]
        cos, sin, pi = np.cos, np.sin, np.pi
        d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * cos(theta2)) + I1 + I2
        d2 = m2 * (lc2**2 + l1 * lc2 * cos(theta2)) + I2
        phi2 = m2 * lc2 * g * cos(theta1 + theta2 - pi / 2.0)
        phi1 = (-m2 * l1 * lc2 * _pow2(dtheta2) * sin(theta2) - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin(theta2)
                + (m1 * lc1 + m2 * l1) * g * cos(theta1 - pi / 2) + phi2)
        if e.book_or_nips == "nips":
            ddtheta2 = (a + d2 / d1 * phi1 - phi2) / (m2 * lc2**2 + I2 - _pow2(d2) / d1)
        else:
            ddtheta2 = (a + d2 / d1 * phi1 - m2 * l1 * lc2 * _pow2(dtheta1) * sin(theta2) - phi2) / (
                m2 * lc2**2 + I2 - _pow2(d2) / d1)
        ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
        return np.stack((dtheta1, dtheta2, ddtheta1, ddtheta2, np.zeros_like(a)), axis=1)

    def shaping_bonus(self, next_state):
        # public code: +0.01 * tip height
        return 0.01 * float(-np.cos(next_state[0]) - np.cos(next_state[0] + next_state[1]))


def _pow2(x: np.ndarray) -> np.ndarray:
    """Gymnasium's `x**2` on a float64 scalar: C `pow`, which is not always x * x (1 ulp apart in ~0.1% of
    values). An array exponent keeps numpy on `pow` (a scalar 2 would take its `square` fast path), so every
    row is bit-equal to `step_from`."""
    return np.power(x, np.full_like(x, 2.0))


def _wrap(x: np.ndarray, m: float, M: float) -> np.ndarray:
    """Gymnasium's acrobot.wrap for every element: the same repeated subtraction / addition."""
    diff = M - m
    while True:
        over = x > M
        if not over.any():
            break
        x = np.where(over, x - diff, x)
    while True:
        under = x < m
        if not under.any():
            break
        x = np.where(under, x + diff, x)
    return x


class RestorableWrapper(GymnasiumRestorable):
    """The hooks route: a Gymnasium env whose unwrapped class offers `get_state()`,
    `set_state(state)`, `observe_state(state)` and `state_bounds` (low, high) itself."""

    required = ("get_state", "set_state", "observe_state", "state_bounds")

    def __init__(self, env_id: str, **kw):
        self.id = env_id
        super().__init__(**kw)
        declared = getattr(self.env, "inert_actions", None)  # optional: the env's own no-ops
        if declared is not None:
            try:
                self.inert_actions = tuple(int(a) for a in declared)
            except (TypeError, ValueError):
                self.inert_actions = None
            if self.inert_actions is None or not all(0 <= a < self.n_actions for a in self.inert_actions):
                raise ConfigError(f"env.id={self.id!r}: {type(self.env).__name__}.inert_actions={declared!r}: "
                                  f"must be action indices in 0..{self.n_actions - 1}")

    def _adopt(self, env):
        missing = [name for name in self.required if not hasattr(env, name)]
        if missing:
            raise ConfigError(
                f"env.id={self.id!r} cannot restore state: its env class {type(env).__name__} lacks "
                f"{', '.join(missing)} (see README, 'Plugging in another env')"
            )
        try:
            low, high = (np.asarray(b, np.float64).reshape(-1) for b in env.state_bounds)
        except (TypeError, ValueError):
            low = high = None
        if low is None or len(low) != len(high) or not len(low):
            raise ConfigError(f"env.id={self.id!r}: {type(env).__name__}.state_bounds must be (low, high), two "
                              f"equal-length sequences of numbers (got {env.state_bounds!r})")
        self.state_dim = len(low)
        self.default_low, self.default_high = tuple(low.tolist()), tuple(high.tolist())

    def _write_state(self, state):
        self.env.set_state(np.array(state, np.float64))  # a copy: never the forest's own row

    def _read_state(self):
        return np.array(self.env.get_state(), np.float64)

    def observe(self, state):
        return np.asarray(self.env.observe_state(np.array(state, np.float64)), np.float32)
