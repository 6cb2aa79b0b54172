"""The forest's nearest-node search (tree.search), one interface with two implementations.

`NearestIndex.nearest_many(forest, targets, tie_break, exclude)`: for each target in turn, the valid node of
best score, never one in `exclude` nor one picked for an earlier target (a lockstep batch's distinct start
nodes); a tie among several nodes goes to tie_break(tied) -> node (the forest's random generator). It stops
before the first target that has no valid node left (the caller adds a root), so the list may be shorter.

ExactScan (exact) scores every node per search in the keys' float32: the reference, O(N) a search.

KDTreeIndex (kdtree) is sublinear and exact in float64: it returns what `guidance.brute_force_nearest`
returns, with its ties: the valid node of highest float64 score, where the score is the cosine of the angle
(cosine_softmax_q) or 2 <f, t> - |f|^2 = |t|^2 - |f - t|^2 (euclidean_state), so in both metrics the best node
is the nearest point in a Euclidean space: unit vectors f / |f| for the cosine, the features themselves
otherwise. Equal best scores (equal features) tie. Where float32 rounds scores that differ by less than
~1e-7 to the same value (or to the wrong order), the exact scan ties (or errs) and the index gives the
float64 nearest; elsewhere both give the same node, tie set and random pick (tested against a float64 scan:
identical forests).

The structure is one dynamic k-d tree, compiled with numba (kdtree.py): new nodes are inserted as the
forest grows, nodes the forest invalidates later leave it lazily, and a re-embedding (new weights) or a
restore rebuilds it. Searches run in batches: one compiled call answers a lockstep batch's rollout starts;
a tie comes back to Python so the forest's random generator breaks it exactly as the scan's does.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

LEAF = 32  # points per leaf before it splits
INVALID = -1e29  # a score at or below this: an invalid node (guidance.INVALID_BIAS)


class NearestIndex(ABC):
    @abstractmethod
    def nearest_many(self, forest, targets: np.ndarray, tie_break, exclude=()) -> list[int]:
        """The nearest valid node of each target in turn (see the module docstring)."""

    def reset(self) -> None:
        """Forget what the index holds (after a re-embedding or a restore)."""

    def nbytes(self) -> int:
        return 0


class ExactScan(NearestIndex):
    """One scan of every node's key per search (float32 scores, as stored)."""

    def nearest_many(self, forest, targets: np.ndarray, tie_break, exclude=()) -> list[int]:
        taken = list(exclude)
        for t in targets:
            scores = forest.scores(t)
            if taken:
                scores[taken] = -np.inf
            i = int(scores.argmax())
            best = scores[i]
            if best <= INVALID:
                break
            tied = np.flatnonzero(scores == best)
            taken.append(int(tie_break(tied)) if tied.size > 1 else i)
        return taken[len(exclude):]


class KDTreeIndex(NearestIndex):
    def __init__(self, *, feat_dim: int, cosine: bool, leaf_size: int = LEAF):
        from rrt_ray.tree import kdtree  # numba compiles (or loads its cache) only where the index is used

        self._k = kdtree
        self.feat_dim = feat_dim
        self.cosine = cosine
        self.leaf_size = int(leaf_size)
        self._mark = np.zeros(0, bool)  # the excluded nodes of the current search (see nearest_many)
        self._cand_ids, self._cand_sc, self._scratch = np.zeros(256, np.int64), np.zeros(256), np.zeros(256)
        self._stack = np.zeros(1024, np.int64)
        self._picks = np.zeros(64, np.int64)
        self.reset()

    # -- maintenance ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every point (after a re-embedding or a restore): the tree is rebuilt at the next search."""
        self.nodes = np.zeros((64, self._k.N_COLS), np.int32)
        self.box = np.zeros((64, 4, self.feat_dim))
        self.split = np.zeros(64)
        self.ids = np.zeros(8 * self.leaf_size, np.int32)
        self.pts = np.zeros((8 * self.leaf_size, self.feat_dim))
        self.meta = self._k.new_meta(self.leaf_size)
        self.fmeta = np.zeros(1)
        self.indexed = 0  # nodes [0, indexed) have been offered to the tree (the valid ones went in)

    def update(self, forest) -> None:
        """Insert the nodes added since the last call that are valid now (and have finite features)."""
        n, k = forest.n_nodes, self._k
        if self.indexed >= n:
            return
        if self.meta[k.ROOT] < 0:  # a (re)build: in Z-order, consecutive inserts share their path
            node_ids, points, codes = k.spatial_order(forest.key, self.indexed, n, self.cosine)
            by = np.argsort(codes, kind="stable")
            node_ids, points = node_ids[by], np.ascontiguousarray(points[by])
            done = 0
            while done < len(node_ids):
                done = k.insert_points(self.nodes, self.box, self.split, self.ids, self.pts, self.meta, self.fmeta,
                                       node_ids, points, done)
                if done < len(node_ids):
                    self._grow(len(node_ids) - done)
        else:
            i = self.indexed
            while i < n:
                i = k.insert_nodes(self.nodes, self.box, self.split, self.ids, self.pts, self.meta, self.fmeta,
                                   forest.key, i, n, self.cosine)
                if i < n:
                    self._grow(n - i)
        self.indexed = n

    def _grow(self, more: int) -> None:
        """Room for `more` points beyond what is used (x1.5: amortised O(1) per point, a third unused at most)."""
        k, leaf = self._k, self.leaf_size
        rows = max(len(self.nodes) * 3 // 2, int(self.meta[k.USED]) + 4 * more // leaf + 64)
        self.nodes = _grown(self.nodes, rows)
        self.box = _grown(self.box, rows)
        self.split = _grown(self.split, rows)
        slots = max(len(self.ids) * 3 // 2, int(self.meta[k.ARENA]) + 2 * more + 4 * leaf)
        self.ids = _grown(self.ids, slots)
        self.pts = _grown(self.pts, slots)

    def nbytes(self) -> int:
        """Bytes the index holds: the node table with its cells, the arena of leaf points, the buffers."""
        return sum(a.nbytes for a in (self.nodes, self.box, self.split, self.ids, self.pts, self._mark,
                                      self._cand_ids, self._cand_sc, self._scratch, self._stack))

    def stats(self) -> dict[str, int]:
        """For the benchmark and tests: tree nodes, depth, points held; since the last rebuild: points
        inserted and removed (invalidated, found by searches), searches, tree nodes they entered, leaf points
        they scored."""
        k, used = self._k, int(self.meta[self._k.USED])
        root = int(self.meta[k.ROOT])
        return {"nodes": used, "depth": int(self.nodes[:used, k.DEPTH].max()) if used else 0,
                "points": int(self.nodes[root, k.COUNT]) if root >= 0 else 0,
                "inserted": int(self.meta[k.INSERTED]), "removed": int(self.meta[k.REMOVED]),
                "searches": int(self.meta[k.SEARCHES]), "visited": int(self.meta[k.VISITED]),
                "scanned": int(self.meta[k.SCANNED])}

    # -- search --------------------------------------------------------------------------------
    def nearest_many(self, forest, targets: np.ndarray, tie_break, exclude=()) -> list[int]:
        k = self._k
        self.update(forest)
        m = len(targets)
        if self.meta[k.ROOT] < 0 or not m:
            return []
        n = forest.n_nodes
        t_all = np.ascontiguousarray(targets, np.float64).reshape(m, self.feat_dim)  # one compiled layout
        if len(self._mark) < n:
            self._mark = np.zeros(2 * n, bool)
        if len(self._picks) < m:
            self._picks = np.zeros(2 * m, np.int64)
        mark, picks = self._mark, self._picks
        exclude = np.asarray(exclude, np.int64)
        mark[exclude] = True
        r = 0
        try:
            while r < m:
                r, ties = k.nearest(self.nodes, self.box, self.split, self.ids, self.pts, self.meta, self.fmeta,
                                    forest.key, mark, t_all, self.cosine, r, self._cand_ids, self._cand_sc,
                                    self._scratch, self._stack, picks)
                if ties == k.MORE_CANDIDATES:
                    size = 2 * len(self._cand_ids)
                    self._cand_ids, self._cand_sc = np.zeros(size, np.int64), np.zeros(size)
                    self._scratch = np.zeros(size)
                elif ties == k.DEEPER_STACK:
                    self._stack = np.zeros(2 * len(self._stack), np.int64)
                elif ties == k.NO_VALID:
                    break
                elif r < m:  # several nodes tie: the forest's random generator breaks it
                    picks[r] = p = int(tie_break(self._cand_ids[:ties].copy()))
                    mark[p] = True
                    r += 1
            return picks[:r].tolist()
        finally:
            mark[exclude] = False
            mark[picks[:r]] = False

    def ties(self, forest, target: np.ndarray, exclude=()) -> np.ndarray:
        """The whole tie set of one search (sorted node ids; empty when no node is valid), for tests and
        benchmarks: what `nearest_many` hands to tie_break when it holds several."""
        tied = []
        got = self.nearest_many(forest, np.asarray(target)[None], lambda t: tied.append(t) or int(t[0]), exclude)
        return tied[0] if tied else np.asarray(got, np.int64)


def _grown(a: np.ndarray, rows: int) -> np.ndarray:
    out = np.zeros((rows,) + a.shape[1:], a.dtype)
    out[: len(a)] = a
    return out
