"""A policy over the forest itself (episodic-control style): the graph's Q at the observation's vertex.

obs -> Q values, as the evaluator and explorers expect of a network: at an observation whose merge cell (or
nearest vertex, within `radius` in normalised L-inf units) the forest holds, the graph values of that vertex;
elsewhere the network's Q (it generalises where the forest is thin). Built from lower-bound values, so an
untried action never outranks a path the forest holds.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rrt_ray.learner.graph_values import ForestGraph


class ForestQ:
    def __init__(self, graph: ForestGraph, q_table: np.ndarray, network: Callable[[np.ndarray], np.ndarray] | None,
                 radius: float | None = None, floor: float | None = None):
        """floor: the lower bound the values were filled with; a vertex whose every action sits at it knows
        no path anywhere better, and there the network acts instead."""
        self.graph, self.q_table, self.network = graph, np.asarray(q_table, np.float32), network
        best = self.q_table.max(axis=1)
        self.knows = best > floor + 1e-6 * max(1.0, abs(floor)) if floor is not None and network is not None else (
            np.ones(len(best), bool))
        # a query within one cell of a vertex (half a step for exact merging of continuous states) uses it
        self.radius = (graph.resolution if graph.resolution > 0 else 0.0) if radius is None else float(radius)
        self.z = ((graph.vertex_obs - graph.low) / graph.span).astype(np.float32)
        self.z_sq = (self.z.astype(np.float64) ** 2).sum(axis=1).astype(np.float32)
        self.hits = 0
        self.queries = 0

    def vertices(self, obs: np.ndarray) -> np.ndarray:
        """The vertex each observation uses (-1: none near enough)."""
        v = self.graph.vertex_of(obs)
        miss = np.flatnonzero(v < 0)
        if len(miss) and self.radius > 0 and len(self.z):
            q = ((np.asarray(obs[miss], np.float64) - self.graph.low) / self.graph.span).astype(np.float32)
            d2 = (q ** 2).sum(axis=1, keepdims=True) + self.z_sq[None, :] - 2.0 * (q @ self.z.T)
            near = d2.argmin(axis=1)
            close = np.abs(self.z[near] - q).max(axis=1) <= self.radius
            v[miss[close]] = near[close]
        return v

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, np.float32)
        if self.network is not None:
            out = np.array(self.network(obs), np.float32)
        else:
            out = np.zeros((len(obs), self.q_table.shape[1]), np.float32)
        v = self.vertices(obs)
        hit = v >= 0
        hit[hit] = self.knows[v[hit]]
        out[hit] = self.q_table[v[hit]]
        self.hits += int(hit.sum())
        self.queries += len(obs)
        return out
