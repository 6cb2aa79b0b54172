"""Compiled kernels of the nearest-node index (tree.search = kdtree; the Python side is index.py).

A dynamic k-d tree over float64 points: every tree node owns a box (its cell) and keeps the bounding box
of the points inserted under it (searches prune on it: with clustered points it is far tighter than the
cell; removals leave it as it is, which only makes it looser); an internal node splits
its cell at the midpoint of the longest side (cell midpoints, not data medians: a forest that grows
outward in sorted order would otherwise grow a chain, one level per leaf); a leaf keeps its points in a
region of the arena, ids and coordinates side by side, so a leaf scan reads contiguous memory; a region
doubles from MIN_REGION slots as its leaf fills (freed regions are reused, per size, through free lists kept
in the free regions themselves). An insert walks down to its leaf and splits it when it holds `leaf` points;
a point outside the root's cell grows the root.

Removal is lazy. The forest invalidates nodes (exhausted, terminal) without telling the index: a search
reads a point's validity in the forest's keys only when the point's score could still win, and moves an
invalid point out of its leaf (a node never becomes valid again until a rebuild). Exhausted regions, where
the random targets keep pointing, so empty themselves, and a subtree whose count is 0 is never entered.

Every kernel that allocates checks for room before each step that allocates and returns early when there
is none, leaving the tree whole: the caller grows the arrays and calls again.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# columns of the node table (int32: a row is half a cache line, and an insert or a search touches ~40)
C0, C1, PARENT, AXIS, COUNT, START, CAP, DEPTH = range(8)
N_COLS = 8
# box[node] rows: the bounding box of the points inserted under it (read by searches), the cell's corners
PTS_LO, PTS_HI, CELL_LO, CELL_HI = range(4)
# split[node]: an internal node's cell midpoint on its axis (child 0 holds the points below it)
# meta (int64): the root (-1: none yet), node rows used, arena slots used, leaf size; since the last
# rebuild: points inserted and removed, searches, tree nodes they entered, leaf points they scored; then the
# heads of the free lists of regions of MIN_REGION, 2 MIN_REGION, ... slots (-1: empty)
ROOT, USED, ARENA, LEAF, INSERTED, REMOVED, SEARCHES, VISITED, SCANNED, FREE0 = range(10)
N_META = 10 + 16
MIN_REGION = 4
SQMAX = 0  # fmeta (float64): the largest |point|^2 inserted (the rounding slack of scores)

INVALID = -1e29  # key[:, -1] at or below this: an invalid node
TIE = 1e-14  # scores this close (relative) are equal: equal features, summed in different orders
SLACK = 1e-12  # rounding of float64 scores and box distances, relative to 1 + |t|^2 + max |f|^2
MAX_DEPTH = 400  # a leaf this deep grows its region instead of splitting (near-equal points)

NO_VALID, MORE_CANDIDATES, DEEPER_STACK = 0, -2, -3  # what nearest returns besides a tie count


@njit(cache=True)
def _new_node(nodes, box, meta, parent, depth):
    i = meta[USED]
    meta[USED] += 1
    nodes[i, C0] = -1
    nodes[i, C1] = -1
    nodes[i, PARENT] = parent
    nodes[i, AXIS] = -1
    nodes[i, COUNT] = 0
    nodes[i, START] = -1
    nodes[i, CAP] = 0
    nodes[i, DEPTH] = depth
    for j in range(box.shape[2]):  # no points yet: every search prunes it
        box[i, PTS_LO, j] = np.inf
        box[i, PTS_HI, j] = -np.inf
    return i


@njit(cache=True)
def _copy_box(box, dst, src, first_row):
    """box rows first_row.. of node src into node dst (explicit loops: slices compile slowly in numba)."""
    for r in range(first_row, box.shape[1]):
        for j in range(box.shape[2]):
            box[dst, r, j] = box[src, r, j]


@njit(cache=True)
def _move(ids, pts, dst, src):
    """Arena slot src into slot dst."""
    ids[dst] = ids[src]
    for j in range(pts.shape[1]):
        pts[dst, j] = pts[src, j]


@njit(cache=True)
def _room(nodes, ids, meta, n_nodes, slots):
    return meta[USED] + n_nodes <= nodes.shape[0] and meta[ARENA] + slots <= ids.shape[0]


@njit(cache=True)
def _region_cap(n):
    cap = MIN_REGION
    while cap < n:
        cap *= 2
    return cap


@njit(cache=True)
def _size_class(meta, cap):
    """The free list of regions of `cap` slots, or -1 (regions above the leaf size, rare: not reused)."""
    c, size = 0, MIN_REGION
    while size < cap:
        size *= 2
        c += 1
    return c if cap <= meta[LEAF] and FREE0 + c < N_META else -1


@njit(cache=True)
def _take_region(meta, ids, cap):
    c = _size_class(meta, cap)
    if c >= 0 and meta[FREE0 + c] >= 0:
        s = meta[FREE0 + c]
        meta[FREE0 + c] = ids[s]  # a free region's first slot holds the next free region
        return s
    s = meta[ARENA]
    meta[ARENA] += cap
    return s


@njit(cache=True)
def _give_region(meta, ids, start, cap):
    c = _size_class(meta, cap)
    if c >= 0:
        ids[start] = meta[FREE0 + c]
        meta[FREE0 + c] = start


def new_meta(leaf):
    meta = np.zeros(N_META, np.int64)
    meta[ROOT] = -1
    meta[LEAF] = leaf
    meta[FREE0:] = -1
    return meta


@njit(cache=True)
def _feature(key, i, cosine, x):
    """Node i's point in x (float64; a unit vector for the cosine metrics): False when the node is invalid
    or its feature is not finite (it never enters the tree)."""
    last = key.shape[1] - 1
    if key[i, last] <= INVALID:
        return False
    sq = 0.0
    for j in range(last):
        x[j] = key[i, j]
        sq += x[j] * x[j]
    if cosine and sq > 0.0:
        norm = np.sqrt(sq)
        for j in range(last):
            x[j] /= norm
    for j in range(last):
        if not np.isfinite(x[j]):
            return False
    return True


@njit(cache=True)
def _bounds(pts, first, stop):
    """The bounding box (low, high corners) of pts[first:stop] (not empty)."""
    lo, hi = pts[first].copy(), pts[first].copy()
    for r in range(first + 1, stop):
        for j in range(pts.shape[1]):
            lo[j] = min(lo[j], pts[r, j])
            hi[j] = max(hi[j], pts[r, j])
    return lo, hi


@njit(cache=True)
def spatial_order(key, start, stop, cosine):
    """The forest's nodes in [start, stop) that have a point (valid, finite) and their points, in Z-order
    (Morton codes over their bounding box): a build inserts them in this order, so consecutive inserts walk
    mostly the same path and find it in cache. The tree does not depend on the order (cells split at their
    midpoints). Returns the node ids, their points and their codes, unsorted: the caller sorts with numpy
    (numba's argsort would add seconds to the first compile)."""
    d = key.shape[1] - 1
    x = np.empty(d)
    found = np.empty(stop - start, np.int64)
    pts = np.empty((stop - start, d))
    m = 0
    for i in range(start, stop):
        if _feature(key, i, cosine, x):
            found[m] = i
            for j in range(d):
                pts[m, j] = x[j]
            m += 1
    codes = np.zeros(m, np.int64)
    if m == 0:
        return found[:0], pts[:0], codes
    lo, hi = _bounds(pts, 0, m)
    bits = min(21, 63 // d)
    scale = np.zeros(d)
    for j in range(d):
        if hi[j] > lo[j]:
            scale[j] = (2.0 ** bits - 1.0) / (hi[j] - lo[j])
    q = np.zeros(d, np.int64)
    for r in range(m):
        for j in range(d):
            q[j] = np.int64((pts[r, j] - lo[j]) * scale[j])
        c = 0
        for b in range(bits - 1, -1, -1):
            for j in range(d):
                c = (c << 1) | ((q[j] >> b) & 1)
        codes[r] = c
    return found[:m], pts[:m], codes


@njit(cache=True)
def insert_points(nodes, box, split, ids, pts, meta, fmeta, node_ids, points, first):
    """Insert points[first:] as nodes node_ids[first:]; returns the position reached (fewer than all: out
    of room, call again from there with more). The first call after a reset sets the root's cell: the box
    of its points, widened by half its largest side (points outside it later grow the root)."""
    m = node_ids.shape[0]
    if meta[ROOT] < 0:
        if first >= m:
            return m
        lo, hi = _bounds(points, first, m)
        side, size = 0.0, 0.0
        for j in range(lo.shape[0]):
            side = max(side, hi[j] - lo[j])
            size = max(size, abs(lo[j]), abs(hi[j]))
        pad = 0.5 * max(side, 1e-6 * (1.0 + size))
        root = _new_node(nodes, box, meta, -1, 0)
        for j in range(lo.shape[0]):
            box[root, CELL_LO, j] = lo[j] - pad
            box[root, CELL_HI, j] = hi[j] + pad
        meta[ROOT] = root
    for r in range(first, m):
        if not _insert(nodes, box, split, ids, pts, meta, fmeta, node_ids[r], points[r]):
            return r
    return m


@njit(cache=True)
def insert_nodes(nodes, box, split, ids, pts, meta, fmeta, key, start, stop, cosine):
    """Insert forest nodes [start, stop) that are valid now into a tree that has a root; returns the first
    not inserted (stop: all; fewer: out of room, call again from there with more)."""
    x = np.empty(pts.shape[1])
    for i in range(start, stop):
        if _feature(key, i, cosine, x) and not _insert(nodes, box, split, ids, pts, meta, fmeta, i, x):
            return i
    return stop


@njit(cache=True)
def _grow_root(nodes, box, split, meta, x):
    """Grow the root's cell until it holds x: False when there is no room for the next step."""
    d = x.shape[0]
    while True:
        root = meta[ROOT]
        a = -1
        for j in range(d):
            if x[j] < box[root, CELL_LO, j] or x[j] > box[root, CELL_HI, j]:
                a = j
                break
        if a < 0:
            return True
        if meta[USED] + 2 > nodes.shape[0]:
            return False
        ext = box[root, CELL_HI, a] - box[root, CELL_LO, a]
        top = _new_node(nodes, box, meta, -1, 0)
        side = _new_node(nodes, box, meta, top, 1)
        _copy_box(box, top, root, PTS_LO)  # the old root's points are the new root's
        _copy_box(box, side, root, CELL_LO)
        if x[a] < box[root, CELL_LO, a]:  # a new cell below the old one, at least as wide
            box[top, CELL_LO, a] = x[a] - ext
            box[side, CELL_LO, a] = x[a] - ext
            box[side, CELL_HI, a] = box[root, CELL_LO, a]
            split[top] = box[root, CELL_LO, a]
            nodes[top, C0], nodes[top, C1] = side, root
        else:
            box[top, CELL_HI, a] = x[a] + ext
            box[side, CELL_LO, a] = box[root, CELL_HI, a]
            box[side, CELL_HI, a] = x[a] + ext
            split[top] = box[root, CELL_HI, a]
            nodes[top, C0], nodes[top, C1] = root, side
        nodes[top, AXIS] = a
        nodes[top, COUNT] = nodes[root, COUNT]
        nodes[root, PARENT] = top
        meta[ROOT] = top


@njit(cache=True)
def _make_room(nodes, box, split, ids, pts, meta, node, x):
    """For a leaf whose region is full: a larger region while it holds fewer than `leaf` points, else a
    split at its cell's midpoint (1: the caller walks down again), or a larger region when its points and
    x are all equal or the cell can no longer be halved (0); -1: no room."""
    d = pts.shape[1]
    start, cnt, cap = nodes[node, START], nodes[node, COUNT], nodes[node, CAP]
    a = 0
    for j in range(1, d):
        if box[node, CELL_HI, j] - box[node, CELL_LO, j] > box[node, CELL_HI, a] - box[node, CELL_LO, a]:
            a = j
    lo, hi = box[node, CELL_LO, a], box[node, CELL_HI, a]
    mid = 0.5 * (lo + hi)
    splittable = cnt >= meta[LEAF] and nodes[node, DEPTH] < MAX_DEPTH and lo < mid and mid < hi
    if splittable:
        differ = False
        for s in range(start, start + cnt):
            for j in range(d):
                if pts[s, j] != x[j]:
                    differ = True
                    break
            if differ:
                break
        splittable = differ
    if not splittable:
        grown = max(2 * cap, MIN_REGION)
        if not _room(nodes, ids, meta, 0, grown):
            return -1
        s2 = _take_region(meta, ids, grown)
        for r in range(cnt):
            _move(ids, pts, s2 + r, start + r)
        if cap:
            _give_region(meta, ids, start, cap)
        nodes[node, START], nodes[node, CAP] = s2, grown
        return 0
    n0 = 0
    for s in range(start, start + cnt):
        if pts[s, a] < mid:
            n0 += 1
    n1 = cnt - n0
    need = (_region_cap(n0) if n0 else 0) + (_region_cap(n1) if n1 else 0)
    if not _room(nodes, ids, meta, 2, need):
        return -1
    depth = nodes[node, DEPTH] + 1
    c0 = _new_node(nodes, box, meta, node, depth)
    c1 = _new_node(nodes, box, meta, node, depth)
    _copy_box(box, c0, node, CELL_LO)
    _copy_box(box, c1, node, CELL_LO)
    box[c0, CELL_HI, a] = mid
    box[c1, CELL_LO, a] = mid
    if n0:
        nodes[c0, CAP] = _region_cap(n0)
        nodes[c0, START] = _take_region(meta, ids, nodes[c0, CAP])
    if n1:
        nodes[c1, CAP] = _region_cap(n1)
        nodes[c1, START] = _take_region(meta, ids, nodes[c1, CAP])
    w0, w1 = nodes[c0, START], nodes[c1, START]
    for s in range(start, start + cnt):
        if pts[s, a] < mid:
            _move(ids, pts, w0, s)
            _widen(box, c0, pts[s])
            w0 += 1
        else:
            _move(ids, pts, w1, s)
            _widen(box, c1, pts[s])
            w1 += 1
    nodes[c0, COUNT], nodes[c1, COUNT] = n0, n1
    _give_region(meta, ids, start, cap)
    nodes[node, START], nodes[node, CAP] = -1, 0
    nodes[node, AXIS], nodes[node, C0], nodes[node, C1] = a, c0, c1
    split[node] = mid
    return 1


@njit(cache=True)
def _widen(box, node, x):
    for j in range(x.shape[0]):
        if x[j] < box[node, PTS_LO, j]:
            box[node, PTS_LO, j] = x[j]
        if x[j] > box[node, PTS_HI, j]:
            box[node, PTS_HI, j] = x[j]


@njit(cache=True)
def _insert(nodes, box, split, ids, pts, meta, fmeta, i, x):
    """Insert point x as node i: False when out of room (the tree whole: counts restored; the boxes the
    walk down widened stay wider, which searches only find looser)."""
    d = x.shape[0]
    if not _grow_root(nodes, box, split, meta, x):
        return False
    node = meta[ROOT]
    while True:
        while nodes[node, C0] >= 0:  # counted and widened on the way down
            nodes[node, COUNT] += 1
            _widen(box, node, x)
            node = nodes[node, C0] if x[nodes[node, AXIS]] < split[node] else nodes[node, C1]
        if nodes[node, COUNT] < nodes[node, CAP]:
            break
        done = _make_room(nodes, box, split, ids, pts, meta, node, x)
        if done < 0:
            p = nodes[node, PARENT]
            while p >= 0:
                nodes[p, COUNT] -= 1
                p = nodes[p, PARENT]
            return False
        if done == 0:
            break  # a split (1) makes the leaf a node the walk goes on through
    s = nodes[node, START] + nodes[node, COUNT]
    ids[s] = i
    for j in range(d):
        pts[s, j] = x[j]
    nodes[node, COUNT] += 1
    _widen(box, node, x)
    sq = 0.0
    for j in range(d):
        sq += x[j] * x[j]
    if sq > fmeta[SQMAX]:
        fmeta[SQMAX] = sq
    meta[INSERTED] += 1
    return True


@njit(cache=True)
def _score(pts, s, tp, t, cosine):
    """cosine: <f, t>; Euclidean: 2 <f, t> - |f|^2 = |t|^2 - |f - t|^2, summed left to right."""
    d = pts.shape[1]
    if cosine:
        acc = pts[s, 0] * tp[0]
        for j in range(1, d):
            acc = acc + pts[s, j] * tp[j]
        return acc
    ft = pts[s, 0] * t[0]
    ff = pts[s, 0] * pts[s, 0]
    for j in range(1, d):
        ft = ft + pts[s, j] * t[j]
        ff = ff + pts[s, j] * pts[s, j]
    return 2.0 * ft - ff


@njit(cache=True)
def _search(nodes, box, split, ids, pts, meta, fmeta, key, excluded, t, tp, tt, cosine, cand_ids, cand_sc, scratch,
            stack):
    """The valid, not excluded nodes of best score (within TIE), sorted, in cand_ids[:k]; returns k
    (0: no valid node) or MORE_CANDIDATES / DEEPER_STACK (grow those buffers and search again). `scratch`
    holds a leaf's scores (as long as the largest leaf)."""
    d = pts.shape[1]
    last = key.shape[1] - 1
    margin = SLACK * (1.0 + tt + fmeta[SQMAX])
    best = -np.inf
    edge = -np.inf
    nc = 0
    stack[0] = meta[ROOT]
    sp = 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        if nodes[node, COUNT] == 0:
            continue
        d2 = 0.0
        for j in range(d):
            v = tp[j]
            if v < box[node, PTS_LO, j]:
                d2 += (box[node, PTS_LO, j] - v) ** 2
            elif v > box[node, PTS_HI, j]:
                d2 += (v - box[node, PTS_HI, j]) ** 2
        bound = 1.0 - 0.5 * d2 if cosine else tt - d2  # no point under this node scores above this
        if bound + margin < edge:
            continue
        meta[VISITED] += 1
        c0 = nodes[node, C0]
        if c0 >= 0:
            if sp + 2 > stack.shape[0]:
                return DEEPER_STACK
            a = nodes[node, AXIS]
            if tp[a] < split[node]:  # the nearer child is searched first (pushed last)
                stack[sp], stack[sp + 1] = nodes[node, C1], c0
            else:
                stack[sp], stack[sp + 1] = c0, nodes[node, C1]
            sp += 2
            continue
        # a leaf: every point scored (contiguous), then only the best ones looked up in the forest's keys
        s0, cnt = nodes[node, START], nodes[node, COUNT]
        if cnt > scratch.shape[0]:
            return MORE_CANDIDATES
        meta[SCANNED] += cnt
        for j in range(cnt):
            scratch[j] = _score(pts, s0 + j, tp, t, cosine)
        while True:
            jb, sb = -1, -np.inf
            for j in range(cnt):
                if scratch[j] > sb:
                    jb, sb = j, scratch[j]
            if jb < 0 or sb < edge:
                break
            i = ids[s0 + jb]
            if key[i, last] <= INVALID:  # invalidated since it was inserted: out of the leaf for good
                cnt -= 1
                _move(ids, pts, s0 + jb, s0 + cnt)
                scratch[jb] = scratch[cnt]
                p = node
                while p >= 0:
                    nodes[p, COUNT] -= 1
                    p = nodes[p, PARENT]
                meta[REMOVED] += 1
                continue
            scratch[jb] = -np.inf  # looked at
            if excluded[i]:
                continue
            if sb > best:
                best = sb
                edge = best - TIE * (1.0 + abs(best))
            if nc == cand_ids.shape[0]:  # drop the candidates a better score has left behind
                k = 0
                for c in range(nc):
                    if cand_sc[c] >= edge:
                        cand_ids[k], cand_sc[k] = cand_ids[c], cand_sc[c]
                        k += 1
                nc = k
                if nc == cand_ids.shape[0]:
                    return MORE_CANDIDATES
            cand_ids[nc] = i
            cand_sc[nc] = sb
            nc += 1
    meta[SEARCHES] += 1
    k = 0
    for c in range(nc):
        if cand_sc[c] >= edge:
            cand_ids[k] = cand_ids[c]
            k += 1
    cand_ids[:k].sort()
    return k


@njit(cache=True)
def nearest(nodes, box, split, ids, pts, meta, fmeta, key, excluded, t_all, cosine, first, cand_ids, cand_sc, scratch,
            stack, picks):
    """Search targets first, first + 1, ... in turn; a target answered by a single node gets it in
    picks[r] and excludes it for the targets after it. Stops at the first target with a tie (its tie set
    in cand_ids[:k]: the caller breaks it), with no valid node, or short of a buffer. Returns (r, k)."""
    d = t_all.shape[1]
    tp = np.empty(d)
    for r in range(first, t_all.shape[0]):
        t = t_all[r]
        tt = 0.0
        for j in range(d):
            tt += t[j] * t[j]
        for j in range(d):  # the cosine metrics compare unit vectors
            tp[j] = t[j] / np.sqrt(tt) if cosine else t[j]
        k = _search(nodes, box, split, ids, pts, meta, fmeta, key, excluded, t, tp, tt, cosine, cand_ids, cand_sc, scratch,
                    stack)
        if k != 1:
            return r, k
        picks[r] = cand_ids[0]
        excluded[cand_ids[0]] = True
    return t_all.shape[0], 1
