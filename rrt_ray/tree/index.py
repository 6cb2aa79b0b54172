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

INVALID = -1e29  # key[:, -1] at or below this: an invalid (or hidden) node
K0 = 16  # points asked of each block per search


class _Block:
    __slots__ = ("start", "stop", "level", "tree", "ids", "cand", "cand_d2", "cand_lo")

    def __init__(self, start, stop, level, tree, ids):
        self.start, self.stop, self.level, self.tree, self.ids = start, stop, level, tree, ids
        self.cand = self.cand_d2 = None  # prefetched (targets, k) node ids and squared distances
        self.cand_lo = 0  # first target slot the prefetch covers

    @property
    def size(self) -> int:
        return len(self.ids)


class KDTreeIndex:
    def __init__(self, *, feat_dim: int, cosine: bool, tail: int = 4096, leafsize: int = 16):
        self.feat_dim = feat_dim
        self.cosine = cosine
        self.tail = int(tail)
        self.leafsize = leafsize
        self.blocks: list[_Block] = []
        self.built = 0  # nodes [0, built) are in blocks
        self._targets: np.ndarray | None = None  # the prefetched batch (float64)
        self.rebuilt_nodes = 0  # nodes (re)inserted into trees, for the benchmark
        self.requeries = 0  # block queries beyond the prefetched k (incomplete blocks)

    # -- maintenance ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every block (after a re-embedding or a restore): rebuilt at the next search."""
        self.blocks = []
        self.built = 0

    def _build(self, forest, start: int, stop: int, level: int) -> _Block:
        # the forest's own validity (never the key: the lockstep path hides live nodes in it for a while);
        # a node once invalid stays invalid, so a block never misses a node that can still win
        valid = forest.valid_mask(start, stop)
        ids = (start + np.flatnonzero(valid)).astype(np.int32)
        pts = forest.search_features(ids)
        tree = cKDTree(pts, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False) if len(ids) else None
        self.rebuilt_nodes += len(ids)
        block = _Block(start, stop, level, tree, ids)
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
                total += b.tree.size * (72 + 16 * self.feat_dim)  # ckdtreenode + its bounding box
        return total

    # -- prefetch ------------------------------------------------------------------------------
    def prefetch(self, targets: np.ndarray) -> None:
        """The next searches are for these targets, in order (slot 0, 1, ...)."""
        self._targets = np.asarray(targets, np.float64)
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
        b.cand, b.cand_d2, b.cand_lo = b.ids[j], d * d, lo

    # -- search --------------------------------------------------------------------------------
    def nearest(self, forest, query: np.ndarray, target: np.ndarray, slot: int | None):
        """(best score, tied node indices sorted) over the forest's valid nodes, or (None, None) when none is.

        query = [scale * target, 1] in the key's dtype (the exact scan's vector); target the feature;
        slot = the target's position in the prefetched batch (None: not prefetched)."""
        if slot is not None:
            self._slot = slot
        self.update(forest)
        key, n = forest.key, forest.n_nodes
        t = np.asarray(target, np.float64)
        tt = float(t @ t)
        slack = 1e-5 * (1.0 + tt)
        parts, d2s, blocks, ks = [], [], [], []
        for b in self.blocks:
            if b.tree is None:
                continue
            if slot is not None and b.cand is not None and b.cand_lo <= slot:
                parts.append(b.cand[slot - b.cand_lo])
                d2s.append(b.cand_d2[slot - b.cand_lo])
            else:
                c, d2 = self._query(b, t, min(K0, b.size))
                parts.append(c)
                d2s.append(d2)
            blocks.append(b)
            ks.append(len(parts[-1]))
        tail = key[self.built:n] @ query
        while True:
            cand = np.concatenate(parts) if parts else np.zeros(0, np.int64)
            sc = key[cand] @ query
            best = max(float(sc.max()) if len(sc) else -np.inf, float(tail.max()) if len(tail) else -np.inf)
            if best > INVALID:
                reach = (2.0 * (1.0 - best) if self.cosine else tt - best) + slack
            else:
                reach = np.inf
            redo = [i for i, b in enumerate(blocks)
                    if ks[i] < b.size and not d2s[i][-1] > reach]  # unseen points could tie or beat
            if not redo:
                break
            for i in redo:
                ks[i] = min(4 * ks[i], blocks[i].size)
                parts[i], d2s[i] = self._query(blocks[i], t, ks[i])
        if best <= INVALID:
            return None, None
        tied = np.concatenate((cand[sc == best], self.built + np.flatnonzero(tail == best)))
        return best, np.unique(tied)  # a node may appear once only: unique sorts, as flatnonzero would

    def _query(self, b: _Block, t: np.ndarray, k: int):
        self.requeries += 1
        d, j = b.tree.query(t, k=k)
        d, j = np.atleast_1d(d), np.atleast_1d(j)
        return b.ids[j], d * d
