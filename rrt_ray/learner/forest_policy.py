"""A policy over the forest itself (episodic-control style): the graph's Q at the observation's vertex.

obs -> Q values, as the evaluator and explorers expect of a network: the graph values of the observation's
merge cell where the forest holds it and it knows a path better than the lowest return; else those of the
nearest vertex that knows one, within `radius` in normalised L-inf units (a cell of unexpanded leaves knows
nothing: its neighbour does); elsewhere the network's Q (it generalises where the forest is thin). Built from lower-bound values, so an untried action never outranks a path the forest holds.
`arrays()` / `from_arrays()` carry it whole in a policy file (kind `forest`).

With `memory`, each episode also learns from its own steps (`EpisodeMemory`, LRTA*): an observation that is not
a vertex borrows its nearest vertex's Q, and where that vertex's best action does not do from here what it does
there (a wall between them), a stateless policy would repeat it for the rest of the episode. With a `repeat_cost`
(learner.margin where the large-margin loss is on), every (observation, action) the episode already took also
costs that much per repeat: where the network ranks actions by a margin rather than by their values (a layout the
forest never grew in), LRTA*'s discount alone takes dozens of repeats to leave a loop.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rrt_ray.learner.graph_values import ForestGraph


class ForestQ:
    def __init__(self, graph: ForestGraph, q_table: np.ndarray, network: Callable[[np.ndarray], np.ndarray] | None,
                 radius: float | None = None, floor: float | None = None, memory: bool = False,
                 repeat_cost: float = 0.0):
        """floor: the lower bound the values were filled with; a vertex whose every action sits at it knows
        no path anywhere better, and there the network acts instead. memory: act through an EpisodeMemory,
        which charges repeat_cost for each time an episode takes an (observation, action) again."""
        self._setup(low=graph.low, span=graph.span, resolution=graph.resolution, vertex_obs=graph.vertex_obs,
                    keys=_vertex_keys(graph), q_table=q_table, network=network,
                    radius=(graph.resolution if graph.resolution > 0 else 0.0) if radius is None else float(radius),
                    floor=floor, gamma=graph.gamma if memory else None, repeat_cost=repeat_cost)

    def _setup(self, *, low, span, resolution, vertex_obs, keys, q_table, network, radius, floor, gamma,
               repeat_cost=0.0):
        self.low, self.span, self.resolution = np.asarray(low, np.float64), np.asarray(span, np.float64), float(resolution)
        self.vertex_obs, self.vertex_keys = np.asarray(vertex_obs, np.float32), np.asarray(keys)
        self.q_table, self.network, self.radius = np.asarray(q_table, np.float32), network, float(radius)
        self.floor = None if floor is None else float(floor)
        self.gamma = None if gamma is None else float(gamma)  # set: episodes act through an EpisodeMemory
        self.repeat_cost = float(repeat_cost)
        self._lookup = {k.tobytes(): i for i, k in enumerate(self.vertex_keys)}
        best = self.q_table.max(axis=1) if len(self.q_table) else np.zeros(0, np.float32)
        self.knows = (best > self.floor + 1e-6 * max(1.0, abs(self.floor))) if (
            self.floor is not None) else np.ones(len(best), bool)
        self._knowing = np.flatnonzero(self.knows)  # the vertices a nearest lookup may land on
        self.z = ((self.vertex_obs[self._knowing] - self.low) / self.span).astype(np.float32)
        self.z_sq = (self.z.astype(np.float64) ** 2).sum(axis=1).astype(np.float32)
        self.hits = 0
        self.queries = 0

    def _keys(self, x: np.ndarray) -> np.ndarray:
        z = (np.asarray(x, np.float64) - self.low) / self.span
        return np.floor(z / self.resolution).astype(np.int64) if self.resolution > 0 else np.ascontiguousarray(z)

    def vertices(self, obs: np.ndarray) -> np.ndarray:
        """The vertex each observation uses (-1: none that knows a path is near enough)."""
        v = np.array([self._lookup.get(k.tobytes(), -1) for k in self._keys(obs)], np.int64)
        v[v >= 0] = np.where(self.knows[v[v >= 0]], v[v >= 0], -1)
        miss = np.flatnonzero(v < 0)
        if len(miss) and self.radius > 0 and len(self.z):
            q = ((np.asarray(obs[miss], np.float64) - self.low) / self.span).astype(np.float32)
            d2 = (q ** 2).sum(axis=1, keepdims=True) + self.z_sq[None, :] - 2.0 * (q @ self.z.T)
            near = d2.argmin(axis=1)
            close = np.abs(self.z[near] - q).max(axis=1) <= self.radius
            v[miss[close]] = self._knowing[near[close]]
        return v

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if self.network is not None:
            out = np.array(self.network(obs), np.float32)
        else:
            out = np.zeros((len(obs), self.q_table.shape[1]), np.float32)
        v = self.vertices(obs)
        hit = v >= 0
        out[hit] = self.q_table[v[hit]]
        self.hits += int(hit.sum())
        self.queries += len(obs)
        return out

    def episodes(self, n: int) -> "EpisodeMemory | None":
        """What the evaluator acts through for n episodes in lockstep (None: this policy alone, stateless)."""
        return EpisodeMemory(self, n, self.gamma, self.repeat_cost) if self.gamma is not None else None

    # -- a policy file's arrays ------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        return {"forest.low": self.low, "forest.span": self.span, "forest.vertex_obs": self.vertex_obs,
                "forest.vertex_keys": self.vertex_keys, "forest.q_table": self.q_table,
                "forest.scalars": np.array([self.resolution, self.radius,
                                            np.nan if self.floor is None else self.floor,
                                            np.nan if self.gamma is None else self.gamma, self.repeat_cost],
                                           np.float64)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], network) -> "ForestQ":
        self = cls.__new__(cls)
        scalars = [float(x) for x in arrays["forest.scalars"]]
        # older files: no memory (3 scalars), no repeat cost (4)
        resolution, radius, floor, gamma, repeat_cost = scalars + [np.nan, 0.0][len(scalars) - 3:]
        self._setup(low=arrays["forest.low"], span=arrays["forest.span"], resolution=resolution,
                    vertex_obs=arrays["forest.vertex_obs"], keys=arrays["forest.vertex_keys"],
                    q_table=arrays["forest.q_table"], network=network, radius=radius,
                    floor=None if np.isnan(floor) else floor, gamma=None if np.isnan(gamma) else gamma,
                    repeat_cost=repeat_cost)
        return self


def episode_memory(q, n: int) -> "EpisodeMemory | None":
    """What n episodes in lockstep act through: a forest policy's memory, or None (q alone, stateless)."""
    return q.episodes(n) if isinstance(q, ForestQ) else None


class EpisodeMemory:
    """LRTA* (Korf, 1990) over each episode's own steps, with the forest's Q as its heuristic.

    Per episode: the steps it took, (observation, action) -> (reward, next observation, terminated), exact in a
    deterministic env, and a value h per observation it has been at. An action it has taken from here is worth
    its reward plus gamma * h of where it led, any other what the forest says; h(here) becomes the best of those.
    So an action that did nothing (walked into a wall the nearest vertex does not have) loses value on every
    repeat until another action is worth more, and a region that leads nowhere is left. In an env whose states
    never repeat (the continuous paper envs) it acts exactly as the forest policy alone. With repeat_cost c, an
    action is also charged c for every time the episode took it from here (h stays the uncharged best)."""

    def __init__(self, policy: ForestQ, n: int, gamma: float, repeat_cost: float = 0.0):
        self.policy, self.gamma, self.repeat_cost = policy, gamma, float(repeat_cost)
        self.h: list[dict[bytes, float]] = [{} for _ in range(n)]
        self.steps: list[dict[tuple[bytes, int], tuple[float, bytes, bool]]] = [{} for _ in range(n)]
        self.taken: list[dict[tuple[bytes, int], int]] = [{} for _ in range(n)]
        self._last: dict[int, bytes] = {}

    def __call__(self, rows: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """Q of each row's episode at its observation."""
        q = np.asarray(self.policy(obs), np.float64)
        for j, (row, o) in enumerate(zip(rows.tolist(), np.asarray(obs, np.float64))):
            here, h, steps = o.tobytes(), self.h[row], self.steps[row]
            for a in range(q.shape[1]) if here in h else ():  # only a state it has been at has steps from it
                known = steps.get((here, a))
                if known is not None and (known[2] or known[1] in h):
                    reward, there, terminated = known
                    q[j, a] = reward + (0.0 if terminated else self.gamma * h[there])
            h[here] = float(q[j].max())
            self._last[row] = here
            if self.repeat_cost:
                taken = self.taken[row]
                q[j] -= self.repeat_cost * np.array([taken.get((here, a), 0) for a in range(q.shape[1])])
        return q

    def observe(self, rows: np.ndarray, actions: np.ndarray, rewards: np.ndarray, next_obs: np.ndarray,
                terminated: np.ndarray) -> None:
        """The step each row's episode just took from the observation it was last asked about."""
        for row, a, r, o, t in zip(rows.tolist(), actions.tolist(), rewards.tolist(),
                                   np.asarray(next_obs, np.float64), terminated.tolist()):
            self.steps[row][(self._last[row], int(a))] = (float(r), o.tobytes(), bool(t))
            key = (self._last[row], int(a))
            self.taken[row][key] = self.taken[row].get(key, 0) + 1


def _vertex_keys(graph: ForestGraph) -> np.ndarray:
    """Each vertex's merge key, as the graph made it (from its float64 observation)."""
    keys = np.empty((graph.n_vertices,) + graph.keys(graph.vertex_obs[:1]).shape[1:],
                    graph.keys(graph.vertex_obs[:1]).dtype) if graph.n_vertices else np.zeros((0, len(graph.low)))
    for k, i in graph._key_lookup.items():
        keys[i] = np.frombuffer(k, keys.dtype)
    return keys
