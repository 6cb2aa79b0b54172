"""The two NearestIndex implementations: kdtree gives the exact scan's answer (same best, same tie set, same
random pick, same forest) wherever float32 scores tell the nodes apart, and the float64 nearest everywhere."""

import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.explorer import Explorer
from rrt_ray.tree import Forest, guidance
from rrt_ray.tree.index import ExactScan, KDTreeIndex
from tests.conftest import random_weights

METRICS = ["cosine_softmax_q", "euclidean_state"]


def small_leaves(ex, leaf=4):
    """Leaves of a few points: a deep tree, many splits, early growth of every array, at test sizes."""
    ex.forest.index.leaf_size = leaf
    ex.forest.index.reset()


def grow_pair(env_id, metric, batch, n=3000, leaf=4, float64_scan=False, **tree):
    """An exact-scan explorer and a kdtree one (small leaves: a deep tree), same seed, same weights, a
    weight sync (re-embedding: a rebuild) half-way. float64_scan: the scan scores float64 keys (the reference
    of the index's float64 answer; the forest keeps float32 keys)."""
    env = make_env(Config(env={"id": env_id}).env)
    w1 = random_weights(env.obs_dim, env.n_actions, seed=1)
    w2 = random_weights(env.obs_dim, env.n_actions, seed=2)
    out = []
    for search in ("exact", "kdtree"):
        cfg = Config(env={"id": env_id}, tree=dict(tree, n_samples=n, rollout_batch=batch, metric=metric, search=search))
        ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=3, weights=w1)
        if search == "kdtree":
            small_leaves(ex, leaf)
        elif float64_scan:
            ex.forest.key = ex.forest.key.astype(np.float64)
            ex.forest._query = ex.forest._query.astype(np.float64)
        ex.grow(n // 2)
        ex.set_weights(1, w2)
        ex.grow(n - n // 2)
        out.append(ex)
    return out


EQUAL = [("MountainCar-v0", "one"), ("CartPole-v1", "one"), ("Acrobot-v1", "one"), ("CartPole-v1", "all")]


@pytest.mark.parametrize("env_id,expand", EQUAL)
@pytest.mark.parametrize("batch", [1, 8])
def test_kdtree_forest_equals_exact_forest(env_id, expand, batch):
    """Where float64 scores tell nodes apart, the kdtree forest is a float64 scan's, node for node, with the
    same random tie-breaks, exclusions and extra roots (a float32 scan ties or mis-orders nodes closer than
    its rounding, ~1e-7: test_kdtree_is_the_float64_nearest)."""
    exact, kd = grow_pair(env_id, "euclidean_state", batch, expand=expand, float64_scan=True)
    a, b = exact.forest, kd.forest
    n = a.n_nodes
    assert n == b.n_nodes and kd.forest.index.stats()["depth"] >= 8
    for name in ("parent", "action", "tried", "state"):
        np.testing.assert_array_equal(getattr(a, name)[:n], getattr(b, name)[:n])
    np.testing.assert_array_equal(a.key[:n, :-1], b.key[:n, :-1])
    assert (a.searches, a.tied_searches, a.tie_size_sum) == (b.searches, b.tied_searches, b.tie_size_sum)
    assert exact.extra_roots == kd.extra_roots


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.parametrize("env_id", ["MountainCar-v0", "CartPole-v1"])
def test_kdtree_is_the_float64_nearest(env_id, metric):
    """On grown forests (invalid nodes, lockstep exclusions done): the index's tie set is the valid
    nodes of best float64 score (brute_force_nearest's metric); mostly the float32 scan's pick too."""
    _, kd = grow_pair(env_id, metric, 8, n=4000)
    f = kd.forest
    kd._refill_targets()
    valid = f.valid_mask()
    feats = f.key[: f.n_nodes, :-1].astype(np.float64)
    agree = 0
    for t in kd._targets[:200]:
        got = [f.index.ties(f, t)]
        t64 = t.astype(np.float64)
        with np.errstate(invalid="ignore"):  # invalid rows are zero vectors
            m = guidance.cosine(feats, t64[None]) if metric == "cosine_softmax_q" else -((feats - t64) ** 2).sum(1)
        m[~valid] = -np.inf
        best = np.flatnonzero(m >= m.max() - 1e-12 * (1 + abs(m.max())))
        assert len(got[0]) >= 1 and set(got[0].tolist()) <= set(best.tolist())
        scores = f.scores(t)
        agree += scores[got[0][0]] == scores.max()
    assert agree / 200 > 0.5  # the float32 scan ties or mis-orders nodes closer than its rounding


def test_kdtree_ties_and_validity_against_brute_force(rng):
    """Many exact duplicates (ties), many invalid nodes: the tie set and the pick match the scan's."""
    f = Forest(state_dim=2, obs_dim=2, n_actions=3, metric="euclidean_state", search="exact")
    grid = rng.integers(0, 6, size=(3000, 2)) / 5.0  # 36 distinct points: every search ties
    for p in grid:
        i = f.add_root(p, p.astype(np.float32), np.ones(3, np.float32) / 3, p.astype(np.float32))
        if rng.random() < 0.4:
            f.terminated[i] = True
            f._invalidate(i)
    idx = KDTreeIndex(feat_dim=2, cosine=False, leaf_size=8)
    for t in rng.uniform(-0.2, 1.2, size=(200, 2)).astype(np.float32):
        scores = f.scores(t)
        tied = np.flatnonzero(scores == scores.max())
        got = [idx.ties(f, t)]
        np.testing.assert_array_equal(got[0], tied)  # equal features tie in float32 and in float64 alike
        ref = guidance.brute_force_nearest("euclidean_state", f.key[: f.n_nodes, :-1], f.valid_mask(), t)
        assert np.allclose(f.key[ref, :-1], f.key[tied[0], :-1])


def test_kdtree_search_is_validated():
    with pytest.raises(ValueError, match="tree.search"):
        Forest(state_dim=2, obs_dim=2, n_actions=3, metric="euclidean_state", search="hnsw")
    with pytest.raises(Exception, match="search"):
        Config(tree={"search": "approximate"})


def test_kdtree_checkpoint_round_trip():
    _, kd = grow_pair("MountainCar-v0", "cosine_softmax_q", 4, n=1200)
    state = kd.get_state()
    cfg = Config(env={"id": "MountainCar-v0"}, tree={"n_samples": 2400, "rollout_batch": 4, "search": "kdtree",
                                                   "metric": "cosine_softmax_q"})
    env = make_env(cfg.env)
    again = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=3, weights=random_weights(env.obs_dim, env.n_actions, seed=2))
    small_leaves(again)
    again.set_state(state)
    a, b = kd.grow(600), again.grow(600)
    np.testing.assert_array_equal(a.parent, b.parent)
    np.testing.assert_array_equal(a.action, b.action)


def roots_forest(points: np.ndarray) -> Forest:
    """An exact-scan forest (the reference) whose nodes are roots at `points` (euclidean_state features)."""
    f = Forest(state_dim=points.shape[1], obs_dim=points.shape[1], n_actions=3, metric="euclidean_state",
               capacity=len(points))
    for p in points:
        f.add_root(p, p.astype(np.float32), np.ones(3, np.float32) / 3, p)
    return f


def float64_ties(f: Forest, t: np.ndarray, excluded=()) -> np.ndarray:
    """The valid, not excluded nodes nearest t in float64 (within the index's tie rounding)."""
    m = -((f.key[: f.n_nodes, :-1].astype(np.float64) - t) ** 2).sum(1)
    m[~f.valid_mask()] = -np.inf
    m[list(excluded)] = -np.inf
    return np.flatnonzero(m >= m.max() - 1e-12 * (1 + abs(m.max())))


def test_kdtree_drops_nodes_invalidated_after_insertion(rng):
    """Nodes the forest invalidates after the index holds them never win, and searches move them out."""
    f = roots_forest(rng.uniform(0, 1, size=(4000, 2)))
    idx = KDTreeIndex(feat_dim=2, cosine=False, leaf_size=8)
    idx.update(f)  # the tree over all 4,000 nodes
    for i in rng.choice(4000, size=3000, replace=False):
        f.terminated[i] = True
        f._invalidate(i)
    for t in rng.uniform(-0.1, 1.1, size=(300, 2)):
        got = idx.ties(f, t)
        np.testing.assert_array_equal(got, float64_ties(f, t))
    assert 0 < idx.stats()["removed"] <= 3000
    assert idx.stats()["points"] == 4000 - idx.stats()["removed"]


def test_kdtree_grows_its_root_and_stays_shallow_on_sorted_inserts(rng):
    """A forest growing outward in order (the reachable set's edge moving) and points far outside the
    first cell: the root grows, the depth stays logarithmic (cell-midpoint splits), answers stay exact."""
    f = Forest(state_dim=2, obs_dim=2, n_actions=3, metric="euclidean_state")
    idx = KDTreeIndex(feat_dim=2, cosine=False, leaf_size=8)
    line = np.stack([np.linspace(0, 1, 20000), np.linspace(0, 0.5, 20000) ** 2], axis=1)
    far = rng.normal(0, 1e6, size=(50, 2))
    for chunk in (*np.array_split(line, 40), far):
        for p in chunk:
            f.add_root(p, p.astype(np.float32), np.ones(3, np.float32) / 3, p)
        idx.update(f)
    assert idx.stats()["points"] == f.n_nodes
    assert idx.stats()["depth"] < 60  # a data-median split would chain: ~20000 / 8 levels
    idx._stack = np.zeros(2, np.int64)  # too shallow for this tree: the search asks for a deeper one
    for t in np.concatenate([rng.uniform(-0.5, 1.5, size=(200, 2)), rng.normal(0, 1e6, size=(50, 2))]):
        got = idx.ties(f, t)
        np.testing.assert_array_equal(got, float64_ties(f, t))


@pytest.mark.parametrize("index", ["exact", "kdtree"])
def test_both_indexes_return_every_duplicate_and_respect_exclusions(index, rng):
    """600 copies of one point (more than a leaf, more than the tie buffer): all of them tie; excluded
    nodes and the picks of earlier targets in the batch never come back."""
    pts = np.concatenate([np.full((600, 2), 0.25), rng.uniform(0, 1, size=(400, 2))])
    f = roots_forest(pts)
    idx = KDTreeIndex(feat_dim=2, cosine=False, leaf_size=8) if index == "kdtree" else ExactScan()

    def ties(t, exclude=()):  # the tie set the index hands to tie_break
        tied = []
        idx.nearest_many(f, np.asarray(t)[None], lambda nodes: tied.append(nodes) or int(nodes[0]), exclude)
        return tied[0]

    np.testing.assert_array_equal(ties([0.25, 0.25]), np.arange(600))
    np.testing.assert_array_equal(ties([0.25, 0.25], exclude=range(0, 600, 2)), np.arange(1, 600, 2))
    targets = np.concatenate([rng.uniform(0, 1, size=(30, 2)), np.full((3, 2), 0.25)])
    picks = idx.nearest_many(f, targets, lambda tied: int(tied[-1]), exclude=[5, 7, 599])
    assert len(picks) == len(targets) and picks[-3:] == [598, 597, 596]
    taken = {5, 7, 599}
    for t, p in zip(targets, picks):
        assert p in float64_ties(f, t, excluded=taken)
        taken.add(p)


def test_kdtree_skips_non_finite_features():
    f = roots_forest(np.array([[0.0, 0.0], [np.nan, 1.0], [1.0, np.inf], [0.9, 0.9]]))
    idx = KDTreeIndex(feat_dim=2, cosine=False)
    assert idx.nearest_many(f, np.array([[1.0, 1.0], [1.0, 1.0]]), None) == [3, 0]
    assert idx.stats()["points"] == 2
