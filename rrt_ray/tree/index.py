"""A sublinear, exact nearest-node search for the forest (tree.search = kdtree).

Every metric's score is a Euclidean distance in feature space (guidance.py):
  cosine (unit features)  score = <f, t>            = 1 - |f - t|^2 / 2
  euclidean_q / _state    score = 2 <f, t> - |f|^2  = |t|^2 - |f - t|^2
so the best-scoring node is the nearest one, and every node scoring >= s lies within
d^2(s) = 2 (1 - s) (cosine) or |t|^2 - s (Euclidean) of the target.

Structure (Bentley-Saxe's logarithmic method over the forest's append-only node order):
  blocks  static scipy cKDTrees over contiguous node ranges [start, stop), built over the nodes valid
          at build time; two blocks of the same level merge into one of the next, so there are
          O(log N / T) of them and each node is rebuilt O(log N / T) times
  tail    the newest < T nodes [built, n), scanned exactly
Nodes that become invalid later stay in their block's tree and are filtered on the forest's key
(`key[:, -1]`, the invalid bias; the lockstep path's hidden nodes are filtered the same way).

A search takes each block's k nearest points, keeps the valid ones, and scores them and the tail
with the forest's own float32 product (`key @ [scale * t, 1]`, as the exact scan does). A block is
*complete* when its k-th point lies beyond d^2(best) + slack (no unseen node can tie or beat the
best) or it has no more points; an incomplete block is asked again with 4k. The result is the
exact scan's: the same best score and the same tie set (sorted by node index), so the random
tie-break draws the same node with the same generator call. Heavily tied forests (saturated
softmax-Q: thousands of equal features) make the tie set itself large and a search O(ties).

Targets come in batches (the explorer draws tree.target_batch at once): `prefetch(targets)` asks
every block for all of them in one call per block, so a search costs one gather, not a Python call
per block. A block built later answers the remaining targets in one call too.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

_EPS = {"f": float(np.finfo(np.float32).eps), "d": float(np.finfo(np.float64).eps)}
INVALID = -1e29  # key[:, -1] at or below this: an invalid (or hidden) node
K0 = 16  # points asked of each block per search


class _Block:
    __slots__ = ("start", "stop", "level", "tree", "ids", "norms", "cand", "cand_d2", "cand_lo")

    def __init__(self, start, stop, level, tree, ids, norms):
        self.start, self.stop, self.level, self.tree, self.ids = start, stop, level, tree, ids
        self.norms = norms  # (smallest, largest) |f| in the block
        self.cand = self.cand_d2 = None  # prefetched (targets, k) node ids and squared distances
        self.cand_lo = 0  # first target slot the prefetch covers

    @property
    def size(self) -> int:
        return len(self.ids)


class KDTreeIndex:
    def __init__(self, *, feat_dim: int, cosine: bool, tail: int = 2048, leafsize: int = 16):
        self.feat_dim = feat_dim
        self.cosine = cosine
        self.tail = int(tail)
        self.leafsize = leafsize
        self.blocks: list[_Block] = []
        self.built = 0  # nodes [0, built) are in blocks
        self._targets: np.ndarray | None = None  # the prefetched batch (float64)
        self.rebuilt_nodes = 0  # nodes (re)inserted into trees, for the benchmark
        self.requeries = 0  # block queries beyond the prefetched k (incomplete blocks)
        self.exact32 = 0  # searches settled by the scan's own float32 scores (the scan's answer exactly)
        self.exact64 = 0  # searches settled by float64 distances (float32 scores tied or too close to tell)
        self._tail_buf = np.zeros((2 * self.tail, feat_dim))  # the tail's float64 search points
        self._tail_from = self._tail_upto = 0

    # -- maintenance ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every block (after a re-embedding or a restore): rebuilt at the next search."""
        self.blocks = []
        self.built = 0
        self._tail_from = self._tail_upto = -1  # the tail's points are stale too

    def _build(self, forest, start: int, stop: int, level: int) -> _Block:
        # the forest's own validity (never the key: the lockstep path hides live nodes in it for a while);
        # a node once invalid stays invalid, so a block never misses a node that can still win
        valid = forest.valid_mask(start, stop)
        ids = (start + np.flatnonzero(valid)).astype(np.int32)
        pts = forest.search_features(ids)
        norm = np.sqrt((pts * pts).sum(1))
        norms = (float(norm.min()), float(norm.max())) if len(ids) else (1.0, 1.0)
        if self.cosine:  # unit vectors in float64: the angle (features are unit only to their dtype's rounding)
            pts /= norm[:, None]
        tree = cKDTree(pts, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False) if len(ids) else None
        self.rebuilt_nodes += len(ids)
        block = _Block(start, stop, level, tree, ids, norms)
        if self._targets is not None:
            self._prefetch_block(block, self._slot)
        return block

    def update(self, forest) -> None:
        """Move whole tails of T nodes into blocks, merging blocks of equal level."""
        n = forest.n_nodes
        if not self.blocks and self.built == 0 and n >= 2 * self.tail:  # a fresh (re)build: one big block
            stop = n - n % self.tail
            level = int(np.log2(stop // self.tail))
            self.blocks.append(self._build(forest, 0, stop, level))
            self.built = stop
        while n - self.built >= self.tail:
            self.blocks.append(self._build(forest, self.built, self.built + self.tail, 0))
            self.built += self.tail
            while len(self.blocks) >= 2 and self.blocks[-1].level == self.blocks[-2].level:
                b, a = self.blocks.pop(), self.blocks.pop()
                self.blocks.append(self._build(forest, a.start, b.stop, a.level + 1))

    def nbytes(self) -> int:
        """Bytes the index holds: per block its tree (points float64, indices, nodes) and node ids."""
        total = 0
        for b in self.blocks:
            total += b.ids.nbytes
            if b.tree is not None:
                total += b.tree.data.nbytes + b.tree.indices.nbytes
                total += b.tree.size * (72 + 16 * b.tree.m)  # ckdtreenode + its bounding box
        return total

    # -- prefetch ------------------------------------------------------------------------------
    def prefetch(self, targets: np.ndarray) -> None:
        """The next searches are for these targets, in order (slot 0, 1, ...)."""
        self._targets = self._point(np.asarray(targets, np.float64))
        self._slot = 0
        for b in self.blocks:
            self._prefetch_block(b, 0)

    def _prefetch_block(self, b: _Block, lo: int) -> None:
        if b.tree is None or self._targets is None or lo >= len(self._targets):
            b.cand = None
            return
        k = min(K0, b.size)
        d, j = b.tree.query(self._targets[lo:], k=k)
        if k == 1:
            d, j = d[:, None], j[:, None]
        b.cand, b.cand_d2, b.cand_lo = j, d * d, lo

    def _point(self, t: np.ndarray) -> np.ndarray:
        """A target (or rows of targets) as a query point of the trees: the unit vector for the cosine metrics."""
        if not self.cosine:
            return t
        return t / np.sqrt((t * t).sum(-1, keepdims=True))

    def _tail_points(self, forest) -> np.ndarray:
        """Search features of the tail nodes [built, n) in float64 (unit vectors for cosine), kept incrementally."""
        n = forest.n_nodes
        if self._tail_from != self.built:
            self._tail_from, self._tail_upto = self.built, self.built
        if self._tail_upto < n:
            lo = self._tail_upto - self.built
            need = n - self.built
            if need > len(self._tail_buf):
                grown = np.zeros((max(need, 2 * len(self._tail_buf)), self.feat_dim))
                grown[:lo] = self._tail_buf[:lo]
                self._tail_buf = grown
            pts = forest.search_features(np.arange(self._tail_upto, n))  # hidden nodes as they are unhidden
            if self.cosine:
                norm = np.sqrt((pts * pts).sum(1))
                pts /= np.where(norm > 0, norm, 1.0)[:, None]
            self._tail_buf[lo:need] = pts
            self._tail_upto = n
        return self._tail_buf[: n - self.built]

    def _reach(self, b: _Block, best: float, tt: float, eps: float) -> float:
        """Squared tree distance within which every point of block b with scan score >= best lies.

        cosine: score = |f| |t| (1 - d^2 / 2) for unit-vector distance d, so d^2 <= 2 - 2 best / (|f| |t|),
        largest at the block's largest |f| (smallest when best < 0). Euclidean: score = |t|^2 - d^2.
        eps: the scores' rounding (the key's dtype); the slack also covers the float32-rounded |f|^2 bias."""
        lo, hi = b.norms
        if self.cosine:
            norm = hi if best >= 0 else lo
            return 2.0 - 2.0 * best / (norm * np.sqrt(tt)) + 64 * eps
        return tt - best + 32 * eps * (1.0 + tt + hi * hi)

    # -- search --------------------------------------------------------------------------------
    def nearest(self, forest, query: np.ndarray, target: np.ndarray, slot: int | None):
        """(best score, tied node indices sorted) over the forest's valid nodes, or (None, None) when none is.

        query = [scale * target, 1] in the key's dtype (the exact scan's vector); target the feature;
        slot = the target's position in the prefetched batch (None: not prefetched)."""
        if slot is not None:
            self._slot = slot
        self.update(forest)
        key, n = forest.key, forest.n_nodes
        if not self.blocks:  # the forest is all tail: the scan itself
            scores = key[:n] @ query
            best = scores.max()
            return (None, None) if best <= INVALID else (best, np.flatnonzero(scores == best))
        t = np.asarray(target, np.float64)
        tp = self._point(t)
        tt = float(t @ t)
        eps = _EPS[key.dtype.char]  # rounding of the scan's scores (and of the stored |f|^2 bias)
        js, d2s, blocks = [], [], []  # per block with a tree: tree point indices and squared distances, ascending
        for b in self.blocks:
            if b.tree is None:
                continue
            if slot is not None and b.cand is not None and 0 <= slot - b.cand_lo < len(b.cand):
                js.append(b.cand[slot - b.cand_lo])
                d2s.append(b.cand_d2[slot - b.cand_lo])
            else:
                j, d2 = self._query(b, tp, min(K0, b.size))
                js.append(j)
                d2s.append(d2)
            blocks.append(b)
        cand = np.concatenate([b.ids[j] for b, j in zip(blocks, js)]) if blocks else np.zeros(0, np.int32)
        # 1. the scan's own scores (its dtype) over the candidates and the tail: its answer when they settle it
        sc = key[cand] @ query
        tail = key[self.built:n] @ query
        best = max(float(sc.max()) if len(sc) else -np.inf, float(tail.max()) if len(tail) else -np.inf)
        if best > INVALID and all(len(j) == b.size or d2[-1] > self._reach(b, best, tt, eps)
                                  for b, j, d2 in zip(blocks, js, d2s)):
            self.exact32 += 1
            tied = np.concatenate((cand[sc == best], self.built + np.flatnonzero(tail == best)))
            return best, (tied if len(tied) == 1 else np.unique(tied))  # sorted, as flatnonzero gives them
        # 2. otherwise float64: the scan's scores cannot tell the nearest nodes apart (saturated or clustered
        #    features): rank by the exact metric (brute_force_nearest's); equal features still tie
        return self._nearest64(forest, t, tp, blocks, js, d2s)

    def _score64(self, pts: np.ndarray, valid: np.ndarray, t: np.ndarray, tp: np.ndarray) -> np.ndarray:
        """The metric in float64 from tree-space points, -inf where not valid: the cosine of the angle
        (unit points, as guidance.cosine), or 2 <f, t> - |f|^2 = |t|^2 - |f - t|^2."""
        s = pts @ tp if self.cosine else 2.0 * (pts @ t) - (pts * pts).sum(1)
        s[~valid] = -np.inf
        return s

    def _nearest64(self, forest, t, tp, blocks, js, d2s):
        key, n = forest.key, forest.n_nodes
        tt = float(t @ t)
        tail = self._score64(self._tail_points(forest), key[self.built:n, -1] > INVALID, t, tp)
        while True:
            cand = np.concatenate([b.ids[j] for b, j in zip(blocks, js)]) if blocks else np.zeros(0, np.int32)
            pts = np.concatenate([b.tree.data[j] for b, j in zip(blocks, js)]) if blocks else np.zeros((0, len(tp)))
            sc = self._score64(pts, key[cand, -1] > INVALID, t, tp)
            best = max(float(sc.max()) if len(sc) else -np.inf, float(tail.max()) if len(tail) else -np.inf)
            if self.cosine:  # unit vectors at cosine c lie at d^2 = 2 - 2c
                edge = 2.0 - 2.0 * best + 1e-12
                redo = [i for i, b in enumerate(blocks) if len(js[i]) < b.size and not d2s[i][-1] > edge]
            else:
                redo = [i for i, b in enumerate(blocks)
                        if len(js[i]) < b.size and not d2s[i][-1] > self._reach(b, best, tt, 1e-14)]
            if not redo:
                break
            for i in redo:
                js[i], d2s[i] = self._query(blocks[i], tp, min(4 * len(js[i]), blocks[i].size))
        if best == -np.inf:
            return None, None
        self.exact64 += 1
        tied = np.concatenate((cand[sc == best], self.built + np.flatnonzero(tail == best)))
        return best, (tied if len(tied) == 1 else np.unique(tied))

    def _query(self, b: _Block, t: np.ndarray, k: int):
        self.requeries += 1
        d, j = b.tree.query(t, k=k)
        return np.atleast_1d(j), np.atleast_1d(d) ** 2
