"""Farama MiniGrid (`pip install -e ".[minigrid]"`, minigrid 3.2.0) as restorable, fully observed envs.

Imported only when a MiniGrid id is asked for (`registry.LAZY`): rrt_ray itself never needs the package.

Hidden state (float64), exact: the layout is a deterministic function of the reset seed, so the seed stands for
walls, door, key and goal, and the rest is what a step can change:

    FourRooms:  (seed, agent x, agent y, agent dir)                                                 4 values
    DoorKey:    (seed, agent x, agent y, agent dir, carrying, key x, key y, door)                   8 values
                carrying 0/1; key x, y = the key's cell, or the agent's while it is carried;
                door = MiniGrid's state code: 0 open, 1 closed, 2 locked

The step count is the tree's `elapsed_steps` (it sets MiniGrid's reward 1 - 0.9 step_count / max_steps).
Restoring = the seed's grid (decoded once per seed from its cached `grid.encode()`), then door, key, agent.

Observation (float32), the state fully observed, over the (W-2) x (H-2) interior cells (the outer wall is fixed):
one 0/1 plane per channel, then the direction one-hot (4), then carrying (DoorKey). Channels:
    FourRooms: wall, goal, agent                                       17*17*3 + 4 = 871 values
    DoorKey:   wall, goal, door locked, door closed, door open, key, agent
               5x5: 3*3*7 + 5 = 68;  8x8: 6*6*7 + 5 = 257
Random targets (`sample_states`): the seed of one of the roots this env was reset to (a root's layout), the
rest uniform in the bounds; `observe` rounds any such point onto the grid.
"""

from __future__ import annotations

import gymnasium as gym
import minigrid  # noqa: F401  (registers the MiniGrid-* ids with Gymnasium)
import numpy as np
from minigrid.core.constants import IDX_TO_COLOR, OBJECT_TO_IDX
from minigrid.core.grid import Grid
from minigrid.core.world_object import Key

from rrt_ray.envs.protocol import BatchStep, GymnasiumRestorable, StepResult, grid_spec
from rrt_ray.envs.registry import EnvSpec, register
from rrt_ray.errors import ConfigError

SEED_HIGH = 1_000_000.0
"""bound of the seed coordinate: training resets draw seeds below eval.seed_base (1,000,000)"""
DIR_VEC = np.array([(1, 0), (0, 1), (-1, 0), (0, -1)])  # MiniGrid's DIR_TO_VEC: right, down, left, up
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(7)
WALL, GOAL, DOOR, KEY = (OBJECT_TO_IDX[k] for k in ("wall", "goal", "door", "key"))
MAX_LAYOUTS = 100_000  # cached seeds; past this the cache starts again (a FourRooms seed is ~2 KB)


class Layout:
    """What a reset seed fixes: the initial grid, its walls and goal, the door's cell, and the start state."""

    def __init__(self, env, seed: int, keyed: bool):
        enc = env.grid.encode()
        self.enc = enc
        self.wall = enc[:, :, 0] == WALL  # (W, H), indexed [x, y]
        self.goal = tuple(int(v) for v in np.argwhere(enc[:, :, 0] == GOAL)[0])
        start = [float(seed), *map(float, env.agent_pos), float(env.agent_dir)]
        self.door = self.key_color = None
        if keyed:
            self.door = tuple(int(v) for v in np.argwhere(enc[:, :, 0] == DOOR)[0])
            key = tuple(int(v) for v in np.argwhere(enc[:, :, 0] == KEY)[0])
            self.key_color = IDX_TO_COLOR[int(enc[key[0], key[1], 1])]
            start += [0.0, float(key[0]), float(key[1]), float(enc[self.door[0], self.door[1], 2])]
        self.start = np.array(start, np.float64)
        self.base: np.ndarray | None = None  # the observation's fixed part (set on first observe)


class MiniGridRestorable(GymnasiumRestorable):
    """One MiniGrid id (FourRooms or DoorKey-*), driven through MiniGrid's own step from any restored state."""

    def __init__(self, env_id: str, max_episode_steps: int | None = None, reward_shaping: str = "none",
                 state_low=None, state_high=None):
        self.id = env_id
        self.env = gym.make(env_id).unwrapped  # MiniGrid truncates itself; the time limit is applied here
        self.env.gen_obs = lambda: None  # the partial 7x7 view is never used: observe() builds the full one
        self.keyed = "DoorKey" in env_id
        self.state_dim = 8 if self.keyed else 4
        w, h = self.env.width, self.env.height
        self.width = w
        low, high = [0.0, 1.0, 1.0, 0.0], [SEED_HIGH, w - 2.0, h - 2.0, 3.0]
        if self.keyed:
            low, high = low + [0.0, 1.0, 1.0, 0.0], high + [1.0, w - 2.0, h - 2.0, 2.0]
        self.state_low = np.asarray(state_low if state_low is not None else low, np.float64)
        self.state_high = np.asarray(state_high if state_high is not None else high, np.float64)
        if self.state_low.shape != (self.state_dim,) or self.state_high.shape != (self.state_dim,):
            raise ConfigError(f"env.id={env_id!r}: state bounds need {self.state_dim} values each")
        if reward_shaping != "none":
            raise ConfigError(f"env.reward_shaping={reward_shaping!r}: not defined for {env_id} (allowed: none)")
        self.reward_shaping, self._shape = reward_shaping, False
        self.max_steps = int(self.env.max_steps)  # MiniGrid's own limit: its reward is scaled by it
        self.max_episode_steps = int(max_episode_steps or self.max_steps)
        self.n_actions = int(self.env.action_space.n)
        # actions MiniGrid's step applies to no state here (tree.inert_actions: declared): done everywhere; in
        # FourRooms, whose grid holds only walls and the goal, pickup, drop and toggle too (_dynamics_many's rules)
        self.inert_actions = (DONE,) if self.keyed else (PICKUP, DROP, TOGGLE, DONE)
        self.channels = 7 if self.keyed else 3
        self.obs_dim = (w - 2) * (h - 2) * self.channels + 4 + int(self.keyed)
        # network.input_features egocentric: every channel but the agent's, centred on it (carrying stays as is)
        self.grid_spec = grid_spec(self.channels, w - 2, h - 2, agent=self.channels - 1, wall=0,
                                   extras=int(self.keyed), view=list(range(self.channels - 1)))
        # Context reads the observation bounds off env.observation_space (network.input_norm: obs_bounds)
        self.env.observation_space = gym.spaces.Box(0.0, 1.0, shape=(self.obs_dim,), dtype=np.float32)
        self._layouts: dict[int, Layout] = {}
        self._loaded: int | None = None  # the seed whose grid env.grid holds
        self._roots: dict[int, None] = {}  # seeds reset to, in order (the forest's roots): targets' layouts
        self._check_shapes()
        self._roots.clear()  # the shape check's reset(0) is no root

    # -- layouts -------------------------------------------------------------------------------------------------
    def layout(self, seed: int) -> Layout:
        lay = self._layouts.get(seed)
        if lay is None:
            if len(self._layouts) >= MAX_LAYOUTS:
                self._layouts.clear()
            self.env.reset(seed=seed)
            self._loaded = seed
            lay = self._layouts[seed] = Layout(self.env, seed, self.keyed)
        return lay

    # -- restore -------------------------------------------------------------------------------------------------
    def _write_state(self, state: np.ndarray, elapsed: int = 0) -> None:
        env, seed = self.env, int(state[0])
        lay = self.layout(seed)
        if self._loaded != seed:
            env.grid = Grid.decode(lay.enc)[0]
            self._loaded = seed
        env.agent_pos = (int(state[1]), int(state[2]))
        env.agent_dir = int(state[3])
        env.step_count = int(elapsed)
        env.carrying = None
        if not self.keyed:
            return
        cells = env.grid.grid
        for i, obj in enumerate(cells):  # the key wherever the last step left it
            if obj is not None and obj.type == "key":
                cells[i] = None
        door = env.grid.get(*lay.door)
        door.is_open, door.is_locked = state[7] == 0, state[7] == 2
        key = Key(lay.key_color)
        if state[4]:
            key.cur_pos = np.array([-1, -1])
            env.carrying = key
        else:
            env.grid.set(int(state[5]), int(state[6]), key)
            key.init_pos = key.cur_pos = (int(state[5]), int(state[6]))

    def _read_state(self) -> np.ndarray:
        env = self.env
        x, y = (float(v) for v in env.agent_pos)
        out = [float(self._loaded), x, y, float(env.agent_dir)]
        if self.keyed:
            door = env.grid.get(*self._layouts[self._loaded].door)
            code = 0.0 if door.is_open else (2.0 if door.is_locked else 1.0)
            if env.carrying is not None:
                out += [1.0, x, y, code]
            else:
                i = next(i for i, o in enumerate(env.grid.grid) if o is not None and o.type == "key")
                out += [0.0, float(i % self.width), float(i // self.width), code]
        return np.array(out, np.float64)

    # -- protocol ------------------------------------------------------------------------------------------------
    def reset(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        state = self.layout(int(seed)).start.copy()
        self._roots[int(seed)] = None
        return state, self.observe(state)

    def step_from(self, state: np.ndarray, elapsed_steps: int, action: int) -> StepResult:
        self._write_state(state, elapsed_steps)
        _, reward, terminated, _, _ = self.env.step(int(action))
        nxt = self._read_state()
        truncated = (elapsed_steps + 1 >= self.max_episode_steps) and not terminated
        return StepResult(nxt, self.observe(nxt), float(reward), bool(terminated), bool(truncated))

    def sample_states(self, n: int, rng: np.random.Generator) -> np.ndarray:
        s = rng.uniform(self.state_low, self.state_high, size=(n, self.state_dim))
        if self._roots:
            roots = np.fromiter(self._roots, np.float64, len(self._roots))
            s[:, 0] = roots[rng.integers(len(roots), size=n)]
        else:
            s[:, 0] = np.floor(s[:, 0])
        return s

    def observe(self, state: np.ndarray) -> np.ndarray:
        """`observe_many` for one state in plain Python (the evaluator's and a one-at-a-time tree's path)."""
        s = [float(v) for v in state]
        lay = self.layout(int(round(s[0])))
        if lay.base is None:
            lay.base = self.observe_many(lay.start[None])[0]
            lay.base[2 * (self.env.width - 2) * (self.env.height - 2):] = 0.0  # keep wall and goal planes
        out = lay.base.copy()
        w, h, c = self.env.width - 2, self.env.height - 2, self.channels
        plane = w * h

        def cell(v: float, size: int) -> int:
            return min(max(int(round(v)) - 1, 0), size - 1)

        out[(c - 1) * plane + cell(s[1], w) * h + cell(s[2], h)] = 1.0
        out[c * plane + min(max(int(round(s[3])), 0), 3)] = 1.0
        if self.keyed:
            door = min(max(int(round(s[7])), 0), 2)
            out[(4 - door) * plane + (lay.door[0] - 1) * h + lay.door[1] - 1] = 1.0
            if s[4] > 0.5:
                out[-1] = 1.0
            else:
                out[5 * plane + cell(s[5], w) * h + cell(s[6], h)] = 1.0
        return out

    def observe_many(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, np.float64).reshape(-1, self.state_dim)
        n, w, h = len(s), self.env.width - 2, self.env.height - 2
        planes = np.zeros((n, self.channels, w, h), np.float32)
        seeds = np.rint(s[:, 0]).astype(np.int64)
        for seed in np.unique(seeds).tolist():
            rows = seeds == seed
            lay = self.layout(seed)
            planes[rows, 0] = lay.wall[1:-1, 1:-1]
            planes[rows, 1, lay.goal[0] - 1, lay.goal[1] - 1] = 1.0
            if self.keyed:
                door = np.clip(np.rint(s[rows, 7]), 0, 2).astype(np.int64)
                planes[np.flatnonzero(rows), 4 - door, lay.door[0] - 1, lay.door[1] - 1] = 1.0
        ax, ay = self._cell(s[:, 1], w), self._cell(s[:, 2], h)
        idx = np.arange(n)
        planes[idx, self.channels - 1, ax, ay] = 1.0
        tail = np.zeros((n, 4 + int(self.keyed)), np.float32)
        tail[idx, np.clip(np.rint(s[:, 3]), 0, 3).astype(np.int64)] = 1.0
        if self.keyed:
            carried = s[:, 4] > 0.5
            tail[:, 4] = carried
            floor = np.flatnonzero(~carried)
            planes[floor, 5, self._cell(s[floor, 5], w), self._cell(s[floor, 6], h)] = 1.0
        return np.concatenate((planes.reshape(n, -1), tail), axis=1)

    @staticmethod
    def _cell(v: np.ndarray, size: int) -> np.ndarray:
        """Grid coordinate -> interior index (rounded and clipped: random targets are any point of the bounds)."""
        return np.clip(np.rint(v).astype(np.int64) - 1, 0, size - 1)

    # -- vectorised dynamics (MiniGrid's step, on columns) ---------------------------------------------------------
    def _dynamics_many(self, states, actions, elapsed=None):
        s = np.asarray(states, np.float64)
        seeds = s[:, 0].astype(np.int64)
        uniq, inv = np.unique(seeds, return_inverse=True)
        lays = [self.layout(int(k)) for k in uniq.tolist()]
        walls = np.stack([lay.wall for lay in lays])[inv]  # (B, W, H)
        goal = np.array([lay.goal for lay in lays])[inv]
        x, y, d = s[:, 1].astype(np.int64), s[:, 2].astype(np.int64), s[:, 3].astype(np.int64)
        fx, fy = x + DIR_VEC[d, 0], y + DIR_VEC[d, 1]
        rows = np.arange(len(s))
        f_wall = walls[rows, fx, fy]
        f_goal = (fx == goal[:, 0]) & (fy == goal[:, 1])
        a = np.asarray(actions, np.int64)
        d = np.where(a == LEFT, (d + 3) % 4, np.where(a == RIGHT, (d + 1) % 4, d))
        out = s.copy()
        if self.keyed:
            door = np.array([lay.door for lay in lays])[inv]
            carry, kx, ky, ds = s[:, 4] > 0.5, s[:, 5].astype(np.int64), s[:, 6].astype(np.int64), s[:, 7]
            f_door = (fx == door[:, 0]) & (fy == door[:, 1])
            f_key = ~carry & (fx == kx) & (fy == ky)
            passable = ~f_wall & ~f_key & (~f_door | (ds == 0))
            pick = (a == PICKUP) & f_key
            drop = (a == DROP) & carry & ~f_wall & ~f_goal & ~f_door
            toggle = (a == TOGGLE) & f_door
            # Door.toggle: a locked door opens only for a carried key (of its colour: DoorKey's are both yellow)
            ds = np.where(toggle & (ds == 2) & carry, 0.0, np.where(toggle & (ds != 2), 1.0 - ds, ds))
            carry = (carry | pick) & ~drop
            kx, ky = np.where(drop, fx, kx), np.where(drop, fy, ky)
        else:
            passable = ~f_wall
        move = (a == FORWARD) & passable
        x, y = np.where(move, fx, x), np.where(move, fy, y)
        terminated = (a == FORWARD) & f_goal
        out[:, 1], out[:, 2], out[:, 3] = x, y, d
        if self.keyed:
            out[:, 4] = carry
            out[:, 5], out[:, 6] = np.where(carry, x, kx), np.where(carry, y, ky)
            out[:, 7] = ds
        step = np.zeros(len(s)) if elapsed is None else np.asarray(elapsed, np.float64)
        reward = np.where(terminated, 1 - 0.9 * ((step + 1) / self.max_steps), 0.0)
        return out, reward, terminated

    def step_many(self, states, elapsed_steps, actions) -> BatchStep:
        elapsed = np.asarray(elapsed_steps, np.int64)
        nxt, reward, terminated = self._dynamics_many(states, actions, elapsed)
        truncated = (elapsed + 1 >= self.max_episode_steps) & ~terminated
        return BatchStep(nxt, self.observe_many(nxt), reward, terminated, truncated)

    def shortest_steps(self, state: np.ndarray, limit: int | None = None) -> int | None:
        """Fewest steps from `state` to the goal (BFS over the exact dynamics), None beyond `limit`."""
        limit = limit or self.max_steps
        seen = {np.asarray(state, np.float64).tobytes()}
        frontier = np.asarray(state, np.float64)[None]
        for depth in range(1, limit + 1):
            acts = np.tile(np.arange(6 if self.keyed else 3), len(frontier))
            nxt, _, term = self._dynamics_many(np.repeat(frontier, 6 if self.keyed else 3, axis=0), acts)
            if term.any():
                return depth
            fresh = []
            for row in nxt:
                if row.tobytes() not in seen:
                    seen.add(row.tobytes())
                    fresh.append(row)
            if not fresh:
                return None
            frontier = np.stack(fresh)
        return None


SOLVED = {"MiniGrid-DoorKey-5x5-v0": 0.85, "MiniGrid-DoorKey-6x6-v0": 0.85, "MiniGrid-DoorKey-8x8-v0": 0.85,
          "MiniGrid-DoorKey-16x16-v0": 0.85, "MiniGrid-FourRooms-v0": 0.7}
"""mean test return counted as solved: success on 9 in 10 episodes at paths up to 1.5x the shortest. Shortest
paths by BFS on test seeds 1,000,000..39: DoorKey-5x5 7-14 steps (mean 10.0, optimal return 0.964),
DoorKey-8x8 10-25 (17.1, 0.976), FourRooms 3-32 (16.7, 0.850)"""


def _factory(env_id: str):
    return lambda **kw: MiniGridRestorable(env_id, **kw)


for _id, _solved in SOLVED.items():
    register(EnvSpec(_id, _factory(_id), 8 if "DoorKey" in _id else 4, _solved, True, deterministic=True,
                     reward_range=(0.0, 1.0), layouts=True, grid_observation=True))
