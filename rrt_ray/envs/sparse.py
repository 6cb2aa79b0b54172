"""Two sparse, hard-exploration tasks of our own, restorable and deterministic, with vectorised dynamics.

    SparsePointMaze-v0  a point in the unit square, four rooms joined by doorways 0.06 wide; moves of 0.025;
                        -1 per step, terminated in the far room's goal box; 200 steps
    SparseKeyDoor-v0    a 9x21 grid of two rooms: fetch the key in the far corner, walk through the locked door,
                        reach the goal; reward 1 only there; 200 steps

Each Gymnasium env steps through the same module-level function its adapter vectorises (`point_step`,
`keydoor_step`), so `step_from` and `step_many` agree bit for bit. `shortest_steps(start)` on each adapter is a
BFS over the true dynamics: the optimum a learned policy is compared with.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from rrt_ray.envs.protocol import GymnasiumRestorable

# -- the point maze ----------------------------------------------------------------------------------------------
STEP = 0.025
"""move length: doorways of 0.06 hold two or three lattice points of any start's offset"""
GAP_HALF = 0.03
WALL = 0.5
GAPS = (0.25, 0.75)
"""doorway centres on each wall: x = 0.5 has gaps at y 0.25, 0.75; y = 0.5 has gaps at x 0.25, 0.75"""
GOAL = 0.9
"""the goal box: x >= 0.9 and y >= 0.9 (the top-right room's corner)"""
POINT_MOVES = np.array([(0.0, STEP), (STEP, 0.0), (0.0, -STEP), (-STEP, 0.0)])  # up, right, down, left


def _in_gap(v: np.ndarray) -> np.ndarray:
    return (np.abs(v - GAPS[0]) < GAP_HALF) | (np.abs(v - GAPS[1]) < GAP_HALF)


def point_step(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, 2) positions and B actions -> next positions, terminated. A move that crosses a wall outside a
    doorway, or leaves the unit square, stays put."""
    x, y = states[:, 0], states[:, 1]
    d = POINT_MOVES[actions]
    # rounded to 1e-6: a move and its reverse return to the very same float, so a start's positions form one
    # lattice (float error would make every path's end a new state); the square's edges block like walls
    # (clipping would start a second lattice at the edge)
    nx, ny = np.round(x + d[:, 0], 6), np.round(y + d[:, 1], 6)
    blocked = (((x < WALL) != (nx < WALL)) & ~_in_gap(y)) | (((y < WALL) != (ny < WALL)) & ~_in_gap(x))
    blocked |= (nx < 0.0) | (nx > 1.0) | (ny < 0.0) | (ny > 1.0)
    nx, ny = np.where(blocked, x, nx), np.where(blocked, y, ny)
    return np.stack((nx, ny), axis=1), (nx >= GOAL) & (ny >= GOAL)


class PointMazeEnv(gym.Env):
    """Hidden state and observation: (x, y), on a 1e-6 grid. Starts uniform in [0.05, 0.25]^2 (the bottom-left
    room)."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.state = np.zeros(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.round(self.np_random.uniform(0.05, 0.25, size=2), 6)
        return self.state.astype(np.float32), {}

    def step(self, action):
        nxt, term = point_step(self.state[None], np.array([int(action)]))
        self.state = nxt[0]
        return self.state.astype(np.float32), -1.0, bool(term[0]), False, {}


class PointMaze(GymnasiumRestorable):
    id = "SparsePointMaze-v0"
    state_dim = 2
    default_low = (0.0, 0.0)
    default_high = (1.0, 1.0)

    def observe(self, state):
        return np.asarray(state, np.float32)

    def _observe_batch(self, states):
        return states.astype(np.float32)

    def observe_many(self, states):
        return np.asarray(states, np.float32).reshape(-1, self.state_dim)

    def _dynamics_many(self, states, actions):
        nxt, term = point_step(states, actions)
        return nxt, np.full(len(states), -1.0), term

    @staticmethod
    def shortest_steps(start, limit: int = 200) -> int | None:
        """Fewest steps from `start` to the goal box (BFS over the exact float dynamics), None beyond `limit`."""
        return _bfs(np.asarray(start, np.float64), point_step, 4, limit)


# -- the key-door grid -------------------------------------------------------------------------------------------
KEYDOOR = (
    "#######################",
    "#K.........#.........G#",
    "#..........#..........#",
    "#..........#..........#",
    "#..........#..........#",
    "#..........#..........#",
    "#..........#..........#",
    "#..........#..........#",
    "#..........#..........#",
    "#..........D..........#",
    "#######################",
)
"""# wall, K key, D door (passable only with the key), G goal. Starts: rows 5-9, columns 7-10 (near the door)"""
_KD = np.array([list(row) for row in KEYDOOR])
KD_WALL = _KD == "#"
KD_DOOR = _KD == "D"
KD_KEY = tuple(int(v) for v in np.argwhere(_KD == "K")[0])
KD_GOAL = tuple(int(v) for v in np.argwhere(_KD == "G")[0])
KD_STARTS = [(r, c) for r in range(5, 10) for c in range(7, 11)]
GRID_MOVES = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])  # up, right, down, left


def keydoor_step(states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, 3) rows (row, col, has_key) and B actions -> next rows, terminated. Walls, and the door without the
    key, keep the agent put; stepping on the key picks it up; stepping on the goal ends the episode."""
    r = states[:, 0].astype(np.int64)
    c = states[:, 1].astype(np.int64)
    key = states[:, 2] > 0.5
    d = GRID_MOVES[actions]
    nr, nc = r + d[:, 0], c + d[:, 1]
    blocked = KD_WALL[nr, nc] | (KD_DOOR[nr, nc] & ~key)
    nr, nc = np.where(blocked, r, nr), np.where(blocked, c, nc)
    key = key | ((nr == KD_KEY[0]) & (nc == KD_KEY[1]))
    term = (nr == KD_GOAL[0]) & (nc == KD_GOAL[1])
    return np.stack((nr, nc, key), axis=1).astype(np.float64), term


def keydoor_observe(states: np.ndarray) -> np.ndarray:
    """One-hot row (9) + one-hot column (21) + has_key: a discrete state a ReLU MLP can separate. Any point
    of the bounds (a random target) is rounded onto the grid first."""
    h, w = KD_WALL.shape[0] - 2, KD_WALL.shape[1] - 2
    s = np.asarray(states, np.float64)
    r = np.clip(np.rint(s[:, 0]).astype(np.int64) - 1, 0, h - 1)
    c = np.clip(np.rint(s[:, 1]).astype(np.int64) - 1, 0, w - 1)
    out = np.zeros((len(s), h + w + 1), np.float32)
    rows = np.arange(len(s))
    out[rows, r] = 1.0
    out[rows, h + c] = 1.0
    out[:, -1] = s[:, 2] > 0.5
    return out


class KeyDoorEnv(gym.Env):
    """Hidden state (row, col, has_key); observation `keydoor_observe` of it (31 values)."""

    def __init__(self):
        n = KD_WALL.shape[0] + KD_WALL.shape[1] - 4 + 1
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(n,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.state = np.zeros(3)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        r, c = KD_STARTS[int(self.np_random.integers(len(KD_STARTS)))]
        self.state = np.array((r, c, 0.0))
        return keydoor_observe(self.state[None])[0], {}

    def step(self, action):
        nxt, term = keydoor_step(self.state[None], np.array([int(action)]))
        self.state = nxt[0]
        return keydoor_observe(nxt)[0], float(term[0]), bool(term[0]), False, {}


class KeyDoor(GymnasiumRestorable):
    id = "SparseKeyDoor-v0"
    state_dim = 3
    default_low = (1.0, 1.0, 0.0)
    default_high = (float(KD_WALL.shape[0] - 2), float(KD_WALL.shape[1] - 2), 1.0)

    def observe(self, state):
        return keydoor_observe(np.asarray(state, np.float64)[None])[0]

    def _observe_batch(self, states):
        return keydoor_observe(states)

    def observe_many(self, states):
        return keydoor_observe(np.asarray(states, np.float64).reshape(-1, self.state_dim))

    def _dynamics_many(self, states, actions):
        nxt, term = keydoor_step(states, actions)
        return nxt, term.astype(np.float64), term

    @staticmethod
    def shortest_steps(start, limit: int = 200) -> int | None:
        """Fewest steps from `start` (row, col, has_key) to the goal (BFS), None beyond `limit`."""
        return _bfs(np.asarray(start, np.float64), keydoor_step, 4, limit)


def _bfs(start: np.ndarray, step, n_actions: int, limit: int) -> int | None:
    """Breadth-first search over a deterministic step function: all actions of a frontier in one call."""
    seen = {start.tobytes()}
    frontier = start[None]
    for depth in range(1, limit + 1):
        nxt, term = step(np.repeat(frontier, n_actions, axis=0), np.tile(np.arange(n_actions), len(frontier)))
        if term.any():
            return depth
        fresh = []
        for row in nxt:
            k = row.tobytes()
            if k not in seen:
                seen.add(k)
                fresh.append(row)
        if not fresh:
            return None
        frontier = np.stack(fresh)
    return None


gym.register(id=PointMaze.id, entry_point=PointMazeEnv, max_episode_steps=200)
gym.register(id=KeyDoor.id, entry_point=KeyDoorEnv, max_episode_steps=200)
