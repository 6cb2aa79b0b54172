"""A sublinear nearest-node search for the forest (tree.search = kdtree): exact in float64.

It returns what `guidance.brute_force_nearest` returns, with its ties: the valid node of highest
float64 score, where the score is the cosine of the angle (cosine metrics) or 2 <f, t> - |f|^2 =
|t|^2 - |f - t|^2 (Euclidean metrics), so in every metric the best node is the nearest point in a
Euclidean space: unit vectors f / |f| for the cosine metrics, the features themselves otherwise.
Equal best scores (equal features) tie and are broken by the caller (the forest's tie-break). With
`tree.score_dtype: float64` this is the exact scan's answer for the Euclidean metrics and the
log-softmax cosine (tested: identical forests); a float32 scan rounds scores that differ by less
than ~1e-7 to the same value (or to the wrong order), and the index then gives the float64 nearest.

Structure (Bentley-Saxe's logarithmic method over the forest's append-only node order):
  blocks  static scipy cKDTrees over contiguous node ranges [start, stop), built over the nodes valid
          at build time; two blocks of the same level merge into one of the next, so there are
          O(log(N / T)) of them and each node is rebuilt O(log(N / T)) times
  tail    the newest < 2T nodes [built, n), scored exactly (their float64 points kept incrementally)
Nodes invalidated later stay in their block's tree and are filtered on the forest's key
(`key[:, -1]`, the invalid bias); the nodes of rollouts in progress come as `exclude`.
A node once invalid never becomes valid again, so a block never misses a node that can still win.

A search takes each block's k nearest points, keeps the valid ones, and scores them and the tail.
A block is *complete* when its k-th point lies beyond the best score's distance (+ rounding slack:
no unseen point can tie or beat it) or it has no more points; an incomplete block is asked again
with 4k, for points within that distance only. Targets come in batches (the explorer draws
tree.target_batch at once): every block is asked for the next WINDOW of them in one call per block,
and their candidates are scored once per window (`_merge`), so a search is a few array operations;
`nearest_many` answers the lockstep path's several rollout starts together, excluding the nodes of
rollouts in progress. Exhausted nodes pile up where targets keep pointing, so a block that
completions keep asking again is rebuilt over its valid nodes (COMPACT, in `update`).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

INVALID = -1e29  # key[:, -1] at or below this: an invalid node
K0 = 16  # points asked of each block per search
COMPACT = 0.25  # a block is rebuilt over its valid nodes when completions asked it for this share of its size
WINDOW = 128  # target slots a prefetch covers: candidates asked for long before their search go stale
TIE = 1e-14  # scores this close (relative) are equal: equal features, summed in different orders
SLACK = 1e-12  # rounding of float64 scores and tree distances, relative to 1 + |t|^2 + |f|^2


class _Block:
    __slots__ = ("start", "stop", "level", "tree", "ids", "sq_max", "cand", "pts", "kth", "cand_lo", "work")

    def __init__(self, start, stop, level, tree, ids, sq_max):
        self.start, self.stop, self.level, self.tree, self.ids = start, stop, level, tree, ids
        self.sq_max = sq_max  # the largest |point|^2 in the block (rounding slack)
        self.cand = self.pts = self.kth = None  # prefetched: node ids (m, k), points (m, k, d), k-th d^2 (m,)
        self.cand_lo = 0  # first target slot the prefetch covers
        self.work = 0  # points asked of it by completions since it was built (compaction: see `update`)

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
        self._targets: np.ndarray | None = None  # the prefetched batch, as tree points
        self._slot = 0
        self.rebuilt_nodes = 0  # nodes (re)inserted into trees, for the benchmark
        self.requeries = 0  # block queries beyond the prefetched k (incomplete blocks)
        self._tail_buf = np.zeros((256, feat_dim))  # the tail's float64 points (grown as needed)
        self._tail_from = self._tail_upto = 0
        self._merged: tuple | None = None  # the blocks' prefetch side by side, scored (see _merge)
        self._mark, self._marked_ids = np.zeros(0, bool), np.zeros(0, np.int64)  # see _marked

    # -- maintenance ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every block (after a re-embedding or a restore): rebuilt at the next search."""
        self.blocks = []
        self.built = 0
        self._merged = None
        self._tail_from = self._tail_upto = -1  # the tail's points are stale too

    def _points(self, forest, ids: np.ndarray) -> np.ndarray:
        pts = forest.search_features(ids)  # float64
        if self.cosine:
            norm = np.sqrt((pts * pts).sum(1))
            pts /= np.where(norm > 0, norm, 1.0)[:, None]
        return pts

    def _build(self, forest, start: int, stop: int, level: int) -> _Block:
        ids = start + np.flatnonzero(forest.valid_mask(start, stop))
        pts = self._points(forest, ids)
        sq_max = float((pts * pts).sum(1).max()) if len(ids) else 0.0
        tree = cKDTree(pts, leafsize=self.leafsize, balanced_tree=False, compact_nodes=False) if len(ids) else None
        self.rebuilt_nodes += len(ids)
        block = _Block(start, stop, level, tree, ids, sq_max)
        self._prefetch_block(block, self._slot)
        self._merged = None
        return block

    def update(self, forest) -> None:
        """Move whole tails of T nodes into blocks, merging blocks of equal level; compact worn blocks.

        Exhausted nodes gather where the random targets keep pointing (the reachable set's edge), and a
        block's k nearest points there are all invalid: every search then asks again with a larger k. A
        block asked for COMPACT x its size in such completions is rebuilt over its valid nodes, which costs
        about what those completions did and empties the region again."""
        for i, b in enumerate(self.blocks):
            if b.work > COMPACT * b.size:
                self.blocks[i] = self._build(forest, b.start, b.stop, b.level)
        n = forest.n_nodes
        if not self.blocks and self.built == 0 and n >= 2 * self.tail:  # a fresh (re)build: one big block
            stop = n - n % self.tail
            self.blocks.append(self._build(forest, 0, stop, int(np.log2(stop // self.tail))))
            self.built = stop
        while n - self.built >= 2 * self.tail:
            self.blocks.append(self._build(forest, self.built, self.built + self.tail, 0))
            self.built += self.tail
            while len(self.blocks) >= 2 and self.blocks[-1].level == self.blocks[-2].level:
                b, a = self.blocks.pop(), self.blocks.pop()
                self.blocks.append(self._build(forest, a.start, b.stop, a.level + 1))

    def nbytes(self) -> int:
        """Bytes the index holds: per block its tree (points, indices, nodes with boxes) and node ids."""
        total = self._tail_buf.nbytes + self._mark.nbytes
        for b in self.blocks:
            total += b.ids.nbytes
            if b.tree is not None:
                total += b.tree.data.nbytes + b.tree.indices.nbytes + b.tree.size * (72 + 16 * b.tree.m)
        return total

    # -- prefetch ------------------------------------------------------------------------------
    def _point(self, t: np.ndarray) -> np.ndarray:
        """Target feature(s) as tree points: unit vectors for the cosine metrics."""
        t = np.asarray(t, np.float64)
        return t / np.sqrt((t * t).sum(-1, keepdims=True)) if self.cosine else t

    def prefetch(self, targets: np.ndarray) -> None:
        """The next searches are for these targets, in order (slots 0, 1, ...)."""
        self._targets = self._point(targets)
        self._slot = 0
        self._merged = None
        for b in self.blocks:
            self._prefetch_block(b, 0)

    def _prefetch_block(self, b: _Block, lo: int, span: int = WINDOW) -> None:
        b.cand = None
        if b.tree is None or self._targets is None or lo >= len(self._targets):
            return
        k = min(K0, b.size)
        d, j = b.tree.query(self._targets[lo:lo + span], k=k)
        j = j.reshape(len(j), k)
        b.cand, b.pts, b.kth, b.cand_lo = b.ids[j], b.tree.data[j], d.reshape(len(d), k)[:, -1] ** 2, lo

    def _merge(self, blocks: list[_Block], slots: np.ndarray) -> tuple | None:
        """(first slot, candidates (m, c), their float64 scores (m, c), k-th distances (m, blocks), blocks that
        hold at most K0 points) over target slots [first, first + m) that every block's prefetch covers and
        that include `slots`, asking the blocks afresh if need be. Built once per window of targets and per
        new block, so a search only re-checks validity. None when the slots are not in the batch."""
        m = self._merged
        if m is None or not (m[0] <= slots[0] and slots[-1] < m[0] + len(m[1])):
            if self._targets is None or slots[-1] >= len(self._targets):
                return None
            if not all(b.cand is not None and b.cand_lo <= slots[0] and slots[-1] < b.cand_lo + len(b.cand)
                       for b in blocks):
                for b in blocks:
                    self._prefetch_block(b, int(slots[0]), max(WINDOW, len(slots)))
            lo = max(b.cand_lo for b in blocks)
            hi = min(b.cand_lo + len(b.cand) for b in blocks)
            tp = self._targets[lo:hi, None, :]
            pts = np.concatenate([b.pts[lo - b.cand_lo:hi - b.cand_lo] for b in blocks], axis=1)
            m = self._merged = (
                lo, np.concatenate([b.cand[lo - b.cand_lo:hi - b.cand_lo] for b in blocks], axis=1),
                self._scores(pts, tp, tp), np.stack([b.kth[lo - b.cand_lo:hi - b.cand_lo] for b in blocks], axis=1),
                np.array([K0 >= b.size for b in blocks], bool))
        return m

    def _tail_points(self, forest) -> np.ndarray:
        n = forest.n_nodes
        if self._tail_from != self.built:
            self._tail_from = self._tail_upto = self.built
        if self._tail_upto < n:
            lo, need = self._tail_upto - self.built, n - self.built
            if need > len(self._tail_buf):
                grown = np.zeros((2 * need, self.feat_dim))
                grown[:lo] = self._tail_buf[:lo]
                self._tail_buf = grown
            self._tail_buf[lo:need] = self._points(forest, np.arange(self._tail_upto, n))
            self._tail_upto = n
        return self._tail_buf[: n - self.built]

    # -- search --------------------------------------------------------------------------------
    def _scores(self, pts: np.ndarray, tp: np.ndarray, t: np.ndarray) -> np.ndarray:
        """float64 scores of points (..., d) against targets broadcast to them: cosine, or 2 <f, t> - |f|^2."""
        if self.cosine:
            return _dot(pts, tp)
        return 2.0 * _dot(pts, t) - _dot(pts, pts)

    def _tail_scores(self, tpts: np.ndarray, tp_all: np.ndarray, t_all: np.ndarray) -> np.ndarray:
        """(m, tail) scores in one BLAS product per term (its order of operations differs from _dot's by
        rounding only: ties are taken within TIE of the best score)."""
        if self.cosine:
            return tp_all @ tpts.T
        return 2.0 * (t_all @ tpts.T) - (tpts * tpts).sum(1)

    def _edge(self, best: float, tt: float) -> float:
        """Squared tree distance within which every point scoring >= best lies."""
        return (2.0 - 2.0 * best if self.cosine else tt - best) + SLACK * (1.0 + tt + self._sq_max)

    def nearest_many(self, forest, targets: np.ndarray, slots: np.ndarray | None, pick, exclude=()) -> int:
        """Search for each target in turn, excluding the nodes in `exclude` and those picked for the ones before it.

        pick(tied) -> node: the forest's tie-break over the sorted tie set. Returns how many targets were
        answered: fewer than given when one has no valid node left (the caller adds a root for it)."""
        if slots is not None:
            self._slot = int(slots[0])
        self.update(forest)
        key, n, built = forest.key, forest.n_nodes, self.built
        m = len(targets)
        t_all = np.asarray(targets, np.float64)
        tp_all = self._point(t_all)
        tt_all = (t_all * t_all).sum(1)
        blocks = [b for b in self.blocks if b.tree is not None]
        self._sq_max = max([b.sq_max for b in blocks], default=0.0)
        merged = self._merge(blocks, np.asarray(slots)) if blocks and slots is not None else None
        pre = merged is not None
        if pre:
            rows = np.asarray(slots) - merged[0]
            cand, sc, kth, full = merged[1][rows], merged[2][rows], merged[3][rows], merged[4]
            sc[key[cand, -1] <= INVALID] = -np.inf
        picked: list[int] = [int(e) for e in exclude]
        if picked and pre:
            sc[self._marked(n, picked)[cand]] = -np.inf
        tpts = self._tail_points(forest)
        tail = self._tail_scores(tpts, tp_all, t_all)
        tail[:, key[built:n, -1] <= INVALID] = -np.inf
        if picked:
            late = np.asarray(picked, np.int64)
            tail[:, late[late >= built] - built] = -np.inf
        for r in range(m):
            t, tp, tt = t_all[r], tp_all[r], float(tt_all[r])
            tr = tail[r]
            if pre:
                c, s = cand[r], sc[r]
                best = max(float(s.max()), float(tr.max()) if len(tr) else -np.inf)
                if not (full | (kth[r] > self._edge(best, tt))).all():
                    c, s, best = self._complete(forest, blocks, t, tp, tt, tr, picked, int(slots[r]))
            elif blocks:
                c, s, best = self._complete(forest, blocks, t, tp, tt, tr, picked)
            else:
                c, s = np.zeros(0, np.int64), np.zeros(0)
                best = float(tr.max()) if len(tr) else -np.inf
            if best == -np.inf:
                return r
            edge = best - TIE * (1.0 + abs(best))  # equal points scored by different routes: rounding apart
            tied = np.concatenate((c[s >= edge], built + np.flatnonzero(tr >= edge)))
            p = int(pick(tied if len(tied) == 1 else np.unique(tied)))
            picked.append(p)
            if r + 1 < m:  # the later targets of this batch must not start where this rollout started
                if p >= built:
                    tail[r + 1:, p - built] = -np.inf
                elif pre:
                    rest = sc[r + 1:]
                    rest[cand[r + 1:] == p] = -np.inf
        return m

    def _marked(self, n: int, nodes: list[int]) -> np.ndarray:
        """A boolean mask over the forest's nodes, True at `nodes` (np.isin sorts: slow on a few ids)."""
        if len(self._mark) < n:
            self._mark = np.zeros(2 * n, bool)
        self._mark[self._marked_ids] = False
        self._marked_ids = np.asarray(nodes, np.int64)
        self._mark[self._marked_ids] = True
        return self._mark

    def _complete(self, forest, blocks, t, tp, tt, tr, picked, slot=None):
        """One search with direct block queries, k grown until every block is complete. With `slot`, each
        block's prefetched candidates for that target slot are the first answer: only incomplete blocks
        are asked again."""
        key = forest.key
        ks = [min(K0, b.size) for b in blocks]
        if slot is None:
            got = [self._query(b, tp, k) for b, k in zip(blocks, ks)]
        else:
            got = [(b.cand[slot - b.cand_lo], b.pts[slot - b.cand_lo], b.kth[slot - b.cand_lo]) for b in blocks]
        while True:
            c = np.concatenate([g[0] for g in got])
            s = self._scores(np.concatenate([g[1] for g in got]), tp, t)
            s[(key[c, -1] <= INVALID) | (self._marked(forest.n_nodes, picked)[c] if picked else False)] = -np.inf
            best = max(float(s.max()) if len(s) else -np.inf, float(tr.max()) if len(tr) else -np.inf)
            edge = self._edge(best, tt)
            redo = [i for i, b in enumerate(blocks) if ks[i] < b.size and not got[i][2] > edge]
            if not redo:
                return c, s, best
            bound = np.sqrt(edge) * (1.0 + 1e-9)  # every point that can tie or beat `best` lies within
            for i in redo:
                ks[i] = min(4 * ks[i], blocks[i].size)
                blocks[i].work += ks[i]
                got[i] = self._query(blocks[i], tp, ks[i], bound)

    def _query(self, b: _Block, tp: np.ndarray, k: int, bound: float = np.inf):
        """(node ids, points, squared distance of the k-th) of the block's k points nearest the target, of
        those within `bound`; fewer than k within it: the block holds no other point there (k-th = inf)."""
        self.requeries += 1
        d, j = b.tree.query(tp, k=k, distance_upper_bound=bound)
        d, j = np.atleast_1d(d), np.atleast_1d(j)
        if not np.isfinite(d[-1]):
            keep = j < b.tree.n
            return b.ids[j[keep]], b.tree.data[j[keep]], np.inf
        return b.ids[j], b.tree.data[j], float(d[-1]) ** 2


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """sum_i a[..., i] * b[..., i], left to right (no BLAS: its order depends on the shapes)."""
    acc = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        acc = acc + a[..., i] * b[..., i]
    return acc
