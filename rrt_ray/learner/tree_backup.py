"""Tree-aware value targets: the best discounted return found below every edge of a forest (pure numpy).

The buffer's transitions form a forest (each carries the id of the state it leaves and of the state
it reaches). For a deterministic env every path in it is a real, repeatable trajectory, so for edge
e = (s --a--> s'):

    G(e) = r(e)                              if s' is terminal
         = r(e) + gamma * max_{c child of s'} G(c)   if s' was expanded
         = r(e) + gamma * leaf_value(e)      otherwise (a leaf: bootstrapped, e.g. max_a Q_target(s', a))

one backward sweep over depth levels, deepest first. Random-walk pools are forests too (chains), where
G is the Monte-Carlo return bootstrapped at the cut.
"""

from __future__ import annotations

import numpy as np


class SubtreeReturns:
    """Precomputes the forest's structure once; `__call__(leaf_value)` is one vectorised sweep."""

    def __init__(self, *, node: np.ndarray, parent: np.ndarray, reward: np.ndarray, terminated: np.ndarray,
                 gamma: float):
        node = np.asarray(node, np.int64)
        parent = np.asarray(parent, np.int64)
        n = len(node)
        order = np.argsort(node, kind="stable")
        if n and (np.diff(node[order]) == 0).any():
            raise ValueError("tree returns: transitions reach duplicate node ids (the buffer is not a forest)")
        pos = np.minimum(np.searchsorted(node[order], parent), max(n - 1, 0))
        found = (node[order][pos] == parent) if n else np.zeros(0, bool)
        self.parent_edge = np.where(found, order[pos], -1)  # the edge that reached this edge's start state
        self.has_child = np.zeros(n, bool)
        self.has_child[self.parent_edge[self.parent_edge >= 0]] = True
        depth = np.zeros(n, np.int64)
        up = self.parent_edge.copy()
        while (live := up >= 0).any():
            depth[live] += 1
            up[live] = self.parent_edge[up[live]]
        by_depth = np.argsort(-depth, kind="stable")
        cuts = np.flatnonzero(np.diff(depth[by_depth])) + 1
        self.levels = np.split(by_depth, cuts) if n else []
        self.reward = np.asarray(reward, np.float64)
        self.alive = ~np.asarray(terminated, bool)
        self.gamma = float(gamma)
        self.n = n

    def __call__(self, leaf_value: np.ndarray) -> np.ndarray:
        """G for every edge; `leaf_value[e]` is used only where edge e reaches an unexpanded, live state."""
        value = np.where(self.has_child, -np.inf, np.asarray(leaf_value, np.float64))
        value[~self.alive] = 0.0
        g = np.empty(self.n, np.float64)
        for idx in self.levels:  # deepest first: every child's G is final before its parent's
            g[idx] = self.reward[idx] + self.gamma * value[idx]
            up = self.parent_edge[idx]
            keep = up >= 0
            np.maximum.at(value, up[keep], g[idx][keep])
        return g
