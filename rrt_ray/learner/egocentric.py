"""An egocentric view of a grid observation (`network.input_features: egocentric`), in numpy, for both networks.

A grid env's observation is one 0/1 plane per channel over its W x H cells (the agent's its own plane), then the
direction one-hot, then extras (DoorKey: carrying). The view re-centres every other channel on the agent's cell and
turns it so that the agent faces one way: the same doorway ahead is then the same input wherever the room is, which
is what lets a network act in layouts it never saw (FourRooms, exact labels, unseen layouts:
`benchmarks/fourrooms_views.py`; docs/learning.md item 12). Cells beyond the grid read as wall.

The view is a gather: for each (agent cell, direction) a fixed row of indices into the observation (padded with a
0 and a 1), so both networks (torch's `QNetwork`, numpy's `NumpyQ`) apply the same table. The layout rides in the
weights as one small int array (`SPEC_KEY`: the env's `grid_spec`, `envs.protocol.grid_spec`), so a saved policy
carries its view.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

SPEC_KEY = "ego_spec"


@lru_cache(maxsize=8)
def _table(spec_bytes: bytes) -> tuple[np.ndarray, int, int, int]:
    spec = np.frombuffer(spec_bytes, np.int64)
    c, w, h, agent, wall, extras = (int(v) for v in spec[:6])
    view = [int(v) for v in spec[6:]]
    obs_dim = c * w * h + 4 + extras
    zero, one = obs_dim, obs_dim + 1  # the padded observation's two constants
    r = w - 1  # every cell of the grid stays in view wherever the agent stands
    size = 2 * r + 1
    di, dj = np.meshgrid(np.arange(size) - r, np.arange(size) - r, indexing="ij")
    rows = []
    for x in range(w):
        for y in range(h):
            cx, cy = x + di, y + dj
            inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
            flat = np.where(inside, cx.clip(0, w - 1) * h + cy.clip(0, h - 1), 0)
            window = np.stack([np.where(inside, ch * w * h + flat, one if ch == wall else zero) for ch in view])
            for d in range(4):  # facing the same way whatever d is (the turn of the view probe)
                turned = np.rot90(window, k=-d, axes=(1, 2)).reshape(-1)
                rows.append(np.concatenate([turned, c * w * h + 4 + np.arange(extras)]))
    table = np.stack(rows).astype(np.int64)  # row (x * H + y) * 4 + d
    return table, agent * w * h, c * w * h, w * h


def table(spec: np.ndarray) -> np.ndarray:
    """Every (agent cell, direction)'s gather indices, row (x * H + y) * 4 + d."""
    return _table(np.asarray(spec, np.int64).tobytes())[0]


def view_dim(spec: np.ndarray) -> int:
    """Width of the view: the network's input width."""
    return int(_table(np.asarray(spec, np.int64).tobytes())[0].shape[1])


def view_rows(spec: np.ndarray, agent_plane_argmax: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Each observation's row of the table (its gather indices), from its agent cell and direction."""
    return table(spec)[np.asarray(agent_plane_argmax) * 4 + np.asarray(direction)]


def locate(spec: np.ndarray) -> tuple[slice, slice]:
    """Where the agent's plane and the direction one-hot sit in the observation."""
    _, agent_at, dir_at, plane = _table(np.asarray(spec, np.int64).tobytes())
    return slice(agent_at, agent_at + plane), slice(dir_at, dir_at + 4)


def egocentric(obs: np.ndarray, spec: np.ndarray) -> np.ndarray:
    """The view of each observation (n, obs_dim) -> (n, view_dim), float32."""
    obs = np.asarray(obs, np.float32)
    agent, direction = locate(spec)
    idx = view_rows(spec, obs[:, agent].argmax(axis=1), obs[:, direction].argmax(axis=1))
    padded = np.concatenate([obs, np.zeros((len(obs), 1), np.float32), np.ones((len(obs), 1), np.float32)], axis=1)
    return np.take_along_axis(padded, idx, axis=1)
