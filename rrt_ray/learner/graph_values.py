"""Values from the forest as a graph: merged states, Bellman optimality backups over the known edges (numpy).

A forest over restorable states is a known graph. States that coincide (or fall in the same cell of a grid
of side `resolution` over the normalised observation) become one vertex, so branches that pass through the
same place share their values. Over the edges e = (u --a--> v) with reward r(e):

    Q(u, a) = mean over the edges from u with action a of  r(e) + gamma * (1 - terminated(e)) * V(v)
    Q(u, a) = fill(u, a)                                        for an action u has not tried
    V(u)    = max_a Q(u, a)

iterated to convergence (value iteration; vectorised over edges). Time-limit truncation bootstraps like any
other edge; termination does not. `fill` is the network's max_a Q_target at the vertex (an estimate), or the
lowest return the rewards allow (then, with exact merging, every value is a return some action sequence
really achieves: a lower bound). Exact for deterministic envs with exact merging (resolution 0) only; a
coarser grid aggregates nearby states and its values are an approximation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rrt_ray.types import Transitions


def auto_resolution(obs: np.ndarray, next_obs: np.ndarray, low: np.ndarray, span: np.ndarray) -> float:
    """Half the median step length (L-inf, in normalised units): cells finer than one step, so that a
    step rarely stays inside its own cell, and coarse enough that revisits of a place merge.
    0 (exact merging) when steps are whole units (one-hot and grid observations)."""
    step = np.abs((next_obs - obs) / span).max(axis=1)
    step = step[step > 0]
    if not len(step):
        return 0.0
    med = float(np.median(step))
    grid_like = np.allclose(obs, np.round(obs)) and np.allclose(next_obs, np.round(next_obs))
    return 0.0 if grid_like else 0.5 * med


def _bounds(both: np.ndarray, low, span) -> tuple[np.ndarray, np.ndarray]:
    """The normalisation of the merge keys: the pool's own range unless given (a zero span counts as 1)."""
    low = both.min(axis=0) if low is None else np.asarray(low, np.float64)
    if span is None:
        span = both.max(axis=0) - low
    return low, np.where(np.asarray(span, np.float64) > 0, span, 1.0)


def pool_resolution(data: Transitions, resolution: float | None) -> float:
    """The merge cell a ForestGraph of `data` would use for `resolution` (None: the auto rule)."""
    if resolution is not None:
        return float(resolution)
    obs, nxt = np.asarray(data.obs, np.float64), np.asarray(data.next_obs, np.float64)
    low, span = _bounds(np.concatenate([obs, nxt]), None, None)
    return auto_resolution(obs, nxt, low, span)


@dataclass(frozen=True)
class Backup:
    q: np.ndarray  # (V, A) Q of every vertex and action (fill where untried)
    v: np.ndarray  # (V,) max_a Q
    sweeps: int
    converged: bool


class ForestGraph:
    """The transitions of a pool merged into vertices; `backup(fill)` runs value iteration over its edges."""

    def __init__(self, data: Transitions, n_actions: int, gamma: float, resolution: float | None = None,
                 low: np.ndarray | None = None, span: np.ndarray | None = None):
        obs = np.asarray(data.obs, np.float64)
        nxt = np.asarray(data.next_obs, np.float64)
        both = np.concatenate([obs, nxt]) if len(obs) else np.zeros((0, obs.shape[1]))
        self.low, self.span = _bounds(both, low, span)
        self.resolution = auto_resolution(obs, nxt, self.low, self.span) if resolution is None else float(resolution)
        self.n_actions, self.gamma = int(n_actions), float(gamma)
        keys = self.keys(both)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        n = len(obs)
        self.src, self.dst = inverse[:n], inverse[n:]
        self.n_vertices = len(first)
        self.vertex_obs = both[first].astype(np.float32)  # one representative observation per vertex
        self.action = np.asarray(data.action, np.int64)
        self.reward = np.asarray(data.reward, np.float64)
        self.alive = ~np.asarray(data.terminated, bool)
        sa = self.src * self.n_actions + self.action
        self.sa, self.sa_index = np.unique(sa, return_inverse=True)
        self.sa_count = np.bincount(self.sa_index, minlength=len(self.sa)).astype(np.float64)
        self.tried = np.zeros((self.n_vertices, self.n_actions), bool)
        self.tried.reshape(-1)[self.sa] = True
        self._key_lookup = {k.tobytes(): i for i, k in enumerate(keys[first])}

    def keys(self, x: np.ndarray) -> np.ndarray:
        """The merge key of each row: its normalised value, exact (resolution 0) or its grid cell."""
        z = (np.asarray(x, np.float64) - self.low) / self.span
        if self.resolution > 0:
            return np.floor(z / self.resolution).astype(np.int64)
        return np.ascontiguousarray(z)

    def vertex_of(self, x: np.ndarray) -> np.ndarray:
        """Vertex id of each row's merge key, -1 where no vertex has it."""
        keys = self.keys(x)
        return np.array([self._key_lookup.get(k.tobytes(), -1) for k in keys], np.int64)

    def backup(self, fill: np.ndarray | float, tol: float = 1e-6, max_sweeps: int = 10_000,
               start: np.ndarray | None = None) -> Backup:
        """Value iteration to convergence. fill: (V, A) values of untried actions (or one scalar);
        start: initial V (a previous backup's, for a warm start), else the lowest fill value."""
        fill = np.broadcast_to(np.asarray(fill, np.float64), (self.n_vertices, self.n_actions))
        q = np.array(fill, np.float64)
        flat = q.reshape(-1)
        v = np.full(self.n_vertices, float(fill.min()) if fill.size else 0.0) if start is None else np.array(start)
        discount = self.gamma * self.alive
        scale = max(1.0, float(np.abs(fill).max()) if fill.size else 1.0, float(np.abs(self.reward).max(initial=0)))
        for sweep in range(1, max_sweeps + 1):
            edge_q = self.reward + discount * v[self.dst]
            flat[self.sa] = np.bincount(self.sa_index, weights=edge_q, minlength=len(self.sa)) / self.sa_count
            new_v = q.max(axis=1)
            delta = float(np.abs(new_v - v).max()) if len(v) else 0.0
            v = new_v
            if delta <= tol * scale:
                return Backup(q=q, v=v, sweeps=sweep, converged=True)
        return Backup(q=q, v=v, sweeps=max_sweeps, converged=False)

    def edge_targets(self, v: np.ndarray) -> np.ndarray:
        """Each transition's value target r + gamma * (1 - terminated) * V(next vertex)."""
        return self.reward + self.gamma * self.alive * v[self.dst]

    def best_actions(self, q: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """(len(vertices), A) bool: the tried actions whose value ties the vertex's best tried one (the goal paths'
        expert actions: in a grid world two routes are often equally short)."""
        q_tried = np.where(self.tried[vertices], q[vertices], -np.inf)
        best = q_tried.max(axis=1, keepdims=True)
        return self.tried[vertices] & (q_tried >= best - 1e-6 * np.maximum(1.0, np.abs(best)))

    def goal_edges(self, q: np.ndarray, max_len: int) -> np.ndarray:
        """The greedy edge (tried actions only) of every vertex whose greedy chain ends in a terminated edge
        within max_len steps: the forest's goal paths, as transition indices (where termination is success)."""
        q_tried = np.where(self.tried, q, -np.inf)
        sa = self.src * self.n_actions + self.action
        first_edge = np.full(self.n_vertices * self.n_actions, -1, np.int64)
        first_edge[sa[::-1]] = np.arange(len(sa))[::-1]  # the earliest edge of each (vertex, action)
        has = self.tried.any(axis=1)
        edge = np.where(has, first_edge[np.arange(self.n_vertices) * self.n_actions + q_tried.argmax(axis=1)], -1)
        succ = np.where(edge >= 0, self.dst[np.maximum(edge, 0)], -1)
        reaches = (edge >= 0) & ~self.alive[np.maximum(edge, 0)]
        for _ in range(max_len):  # reaches(u) = its greedy edge terminates, or its successor reaches
            grown = reaches | ((succ >= 0) & reaches[np.maximum(succ, 0)] & (edge >= 0))
            if (grown == reaches).all():
                break
            reaches = grown
        return np.sort(edge[reaches])


class GraphTargets:
    """Graph-value targets beside a fixed pool (slot i = data[i]), and the goal paths' (obs, action) pairs.

    Recomputed whenever the fill it bootstraps from (the target net, tree_leaf: target_q) may have changed,
    warm-started from the last values; computed once with lower-bound fill (then they never change).
    max_path: the longest goal path to follow (the env's time limit); 0 where termination is not success
    (CartPole's pole falling): then there are no goal paths at all."""

    def __init__(self, data: Transitions, learner, low: float | None, max_path: int):
        cfg = learner.cfg
        self.data, self.learner, self.max_path = data, learner, max_path
        self.graph = ForestGraph(data, learner.n_actions, cfg.gamma, resolution=cfg.graph_resolution)
        # the lowest return the rewards allow: the env's bound when it registers one, else the pool's rewards'
        self.low = low if low is not None else min(0.0, float(np.min(data.reward, initial=0.0))) / (1.0 - cfg.gamma)
        self.refresh_every = cfg.target_update_every if cfg.tree_leaf == "target_q" else None  # as the target net copies
        self.result: Backup | None = None
        self.targets: np.ndarray | None = None
        self.expert = np.zeros(0, np.int64)
        self.expert_mask = np.zeros((0, learner.n_actions), bool)  # per goal-path edge: its vertex's best actions
        self._pessimistic: Backup | None = None
        self._radius: float | None = None

    def fill(self) -> np.ndarray | float:
        return self.learner.target_q(self.graph.vertex_obs) if self.refresh_every else self.low

    def refresh(self) -> None:
        start = None if self.result is None else self.result.v
        self.result = self.graph.backup(self.fill(), start=start)
        self.targets = self.graph.edge_targets(self.result.v).astype(np.float32)
        # a terminated edge is a goal only where termination is success: elsewhere it is a failure to avoid
        self.expert = self.graph.goal_edges(self.result.q, self.max_path) if self.max_path > 0 else self.expert
        self.expert_mask = self.graph.best_actions(self.result.q, self.graph.src[self.expert])

    def at(self, index: np.ndarray, update: int) -> np.ndarray:
        if self.result is None or (self.refresh_every and update % self.refresh_every == 0):
            self.refresh()
        return self.targets[index]

    def pessimistic(self) -> Backup:
        """Values with lower-bound fill: only what the forest's own paths achieve (the forest policy acts on
        these; an untried action never looks better than the worst return)."""
        if not self.refresh_every:
            if self.result is None:
                self.refresh()
            return self.result
        if self._pessimistic is None:
            self._pessimistic = self.graph.backup(self.low)
        return self._pessimistic

    def lookup_radius(self) -> float:
        """How far a non-vertex observation borrows its nearest vertex by default: the merge cell, or for exact
        vertices half the median step (`pool_resolution`'s rule); computed once, the pool being fixed."""
        if self._radius is None:
            self._radius = self.graph.resolution or pool_resolution(self.data, None)
        return self._radius

    def forest_values(self) -> tuple[ForestGraph, np.ndarray]:
        """The graph the forest policy acts on (this one: exact vertices unless learner.graph_resolution merges
        cells) and its lower-bound Q."""
        return self.graph, self.pessimistic().q

    def expert_batch(self, size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        rows = rng.integers(len(self.expert), size=min(size, len(self.expert))) if len(self.expert) else \
            np.zeros(0, np.int64)
        pick = self.expert[rows]
        return {"expert_obs": self.data.obs[pick], "expert_action": self.data.action[pick],
                "expert_mask": self.expert_mask[rows]}

    def stats(self) -> dict[str, float]:
        r = self.result
        return {"graph/vertices": float(self.graph.n_vertices), "graph/resolution": self.graph.resolution,
                "graph/sweeps": float(r.sweeps if r else 0), "graph/goal_path_edges": float(len(self.expert))}


class GrowingGraphTargets:
    """Graph targets beside a buffer that only grows (online mode; slot i = the i-th transition collected).

    Rebuilt over everything collected once the buffer has grown by `growth` since the last build (and on
    `final`), so a rebuild costs O(total) about log(N)/log(1 + growth) times in a run. Slots newer than the
    last build have no graph value yet: -inf, which td_graph_bound's max turns into plain TD."""

    def __init__(self, learner, low: float | None, max_path: int, growth: float = 0.25):
        self.learner, self.low, self.max_path, self.growth = learner, low, max_path, float(growth)
        self.current: GraphTargets | None = None
        self.size = 0
        self.builds = 0

    def due(self, n: int, final: bool = False) -> bool:
        return n > self.size and (final or self.current is None or n >= self.size * (1.0 + self.growth))

    def rebuild(self, data: Transitions) -> None:
        self.current = GraphTargets(data, self.learner, self.low, self.max_path)
        self.size, self.builds = len(data), self.builds + 1

    def at(self, index: np.ndarray, update: int) -> np.ndarray:
        out = np.full(len(index), -np.inf, np.float32)
        if self.current is not None:
            inside = index < self.size
            out[inside] = self.current.at(index[inside], update)
        return out

    def stats(self) -> dict[str, float]:
        base = self.current.stats() if self.current is not None else {}
        return {**base, "graph/builds": float(self.builds), "graph/covered": float(self.size)}
