"""A plug-in env for rrt-ray: four rooms, one sparse reward in the far corner.

Run it by its `module:EnvId` name, with this folder importable in every process:

    PYTHONPATH=$PWD/examples rrt-ray run examples/rooms.yaml          # env.id: rooms_env:Rooms-v0

The grid (`#` wall, `S` start room's corner, `G` goal). The agent starts on a random cell of the
top-left room (drawn from the reset seed), moves up/right/down/left (a move into a wall stays
put) and gets reward 1 on reaching G, which ends the episode; every other step gives 0. Gymnasium
truncates an episode after 100 steps. Dynamics are deterministic.

What rrt-ray needs from it, by the "hooks" route (no adapter class):

* a Gymnasium registration with `max_episode_steps` (the tree and the evaluator apply that limit);
* on the env class: `get_state()`, `set_state(state)`, `observe_state(state)` and `state_bounds`,
  so the tree can branch from any node it has stored;
* optional facts on the class: `solved_threshold`, `goal_on_termination`, `deterministic`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

LAYOUT = (
    "###########",
    "#S...#....#",
    "#....#....#",
    "#.........#",
    "#....#....#",
    "##.#####.##",
    "#....#....#",
    "#....#....#",
    "#.........#",
    "#....#...G#",
    "###########",
)
MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))  # up, right, down, left


class FourRooms(gym.Env):
    """Hidden state: (row, col) as float64. Observation: (row, col) / 10 as float32."""

    solved_threshold = 0.9
    """"solved": a mean return of 0.9, the goal reached on 9 of every 10 evaluation seeds"""
    goal_on_termination = True
    """termination means the goal was reached (success), not a failure"""
    deterministic = True
    """the same state and action always give the same next state and reward"""

    def __init__(self):
        self.walls = np.array([[c == "#" for c in row] for row in LAYOUT])
        self.goal = next((r, c) for r, row in enumerate(LAYOUT) for c, ch in enumerate(row) if ch == "G")
        self.start_cells = [(r, c) for r in range(1, 5) for c in range(1, 5)]  # the top-left room
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.pos = self.start_cells[0]

    # -- what rrt-ray calls ------------------------------------------------------------------
    state_bounds = ((1.0, 1.0), (9.0, 9.0))
    """(low, high) of the hidden state: the box the tree draws its random targets from"""

    def get_state(self) -> np.ndarray:
        return np.array(self.pos, np.float64)

    def set_state(self, state) -> None:
        self.pos = (int(round(state[0])), int(round(state[1])))

    def observe_state(self, state) -> np.ndarray:
        # a pure function of the state: random targets are any point in state_bounds, not only cells
        return np.asarray(state, np.float32) / 10.0

    # -- the Gymnasium API -------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.start_cells[int(self.np_random.integers(len(self.start_cells)))]
        return self.observe_state(self.pos), {}

    def step(self, action):
        dr, dc = MOVES[int(action)]
        r, c = self.pos[0] + dr, self.pos[1] + dc
        if not self.walls[r, c]:
            self.pos = (r, c)
        reached = self.pos == self.goal
        return self.observe_state(self.pos), float(reached), reached, False, {}


gym.register(id="Rooms-v0", entry_point=FourRooms, max_episode_steps=100)
