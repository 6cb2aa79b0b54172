"""tree.search = kdtree gives the exact scan's answer: same best, same tie set, same random pick, same forest."""

import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.explorer import Explorer
from rrt_ray.tree import Forest, guidance
from rrt_ray.tree.index import KDTreeIndex
from tests.conftest import random_weights

METRICS = ["cosine_softmax_q", "cosine_log_softmax_q", "euclidean_q", "euclidean_state"]


def grow_pair(env_id, metric, batch, n=3000, tail=128, **tree):
    """An exact-scan explorer and a kdtree one (a small tail: many blocks and merges), same seed,
    same weights, a weight sync (re-embedding) half-way."""
    env = make_env(Config(env={"id": env_id}).env)
    w1 = random_weights(env.obs_dim, env.n_actions, seed=1)
    w2 = random_weights(env.obs_dim, env.n_actions, seed=2)
    if metric == "cosine_log_softmax_q":
        tree["score_dtype"] = "float64"
    out = []
    for search in ("exact", "kdtree"):
        cfg = Config(env={"id": env_id}, tree=dict(tree, n_samples=n, rollout_batch=batch, metric=metric, search=search))
        ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=3, weights=w1)
        if ex.forest.index is not None:
            ex.forest.index.tail = tail
        ex.grow(n // 2)
        ex.set_weights(1, w2)
        ex.grow(n - n // 2)
        out.append(ex)
    return out


EQUAL = [(env, metric) for env in ("MountainCar-v0", "CartPole-v1", "Acrobot-v1")
         for metric in ("cosine_log_softmax_q", "euclidean_state")] + [("CartPole-v1", "euclidean_q"), ("Acrobot-v1", "euclidean_q")]


@pytest.mark.parametrize("env_id,metric", EQUAL)
@pytest.mark.parametrize("batch", [1, 8])
def test_kdtree_forest_equals_exact_forest(env_id, metric, batch):
    """Where float64 scores tell nodes apart, the kdtree forest is the exact scan's (score_dtype float64),
    node for node, with the same random tie-breaks."""
    exact, kd = grow_pair(env_id, metric, batch, score_dtype="float64")
    a, b = exact.forest, kd.forest
    n = a.n_nodes
    assert n == b.n_nodes and len(kd.forest.index.blocks) >= 2
    for name in ("parent", "action", "tried", "state", "key"):
        np.testing.assert_array_equal(getattr(a, name)[:n], getattr(b, name)[:n])
    assert (a.searches, a.tied_searches, a.tie_size_sum) == (b.searches, b.tied_searches, b.tie_size_sum)


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.parametrize("env_id", ["MountainCar-v0", "CartPole-v1"])
def test_kdtree_is_the_float64_nearest(env_id, metric):
    """On grown forests (blocks, invalid nodes, lockstep exclusions done): the index's tie set is the valid
    nodes of best float64 score (brute_force_nearest's metric); mostly the float32 scan's pick too."""
    _, kd = grow_pair(env_id, metric, 8, n=4000)
    f = kd.forest
    kd._refill_targets()
    valid = f.valid_mask()
    feats = f.key[: f.n_nodes, :-1].astype(np.float64)
    agree = 0
    for t in kd._targets[:200]:
        got = []
        f.index.nearest_many(f, t[None], None, lambda tied: got.append(tied) or int(tied[0]))
        t64 = t.astype(np.float64)
        with np.errstate(invalid="ignore"):  # invalid rows are zero vectors
            m = guidance.cosine(feats, t64[None]) if metric in guidance.COSINE else -((feats - t64) ** 2).sum(1)
        m[~valid] = -np.inf
        best = np.flatnonzero(m >= m.max() - 1e-12 * (1 + abs(m.max())))
        assert len(got[0]) >= 1 and set(got[0].tolist()) <= set(best.tolist())
        q = f._query
        q[:-1] = t
        q[:-1] *= f.scale
        scores = f.key[: f.n_nodes] @ q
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
    idx = KDTreeIndex(feat_dim=2, cosine=False, tail=256)
    for t in rng.uniform(-0.2, 1.2, size=(200, 2)).astype(np.float32):
        q = f._query
        q[:-1] = t
        q[:-1] *= f.scale
        scores = f.key[: f.n_nodes] @ q
        tied = np.flatnonzero(scores == scores.max())
        got = []
        idx.nearest_many(f, t[None], None, lambda ties: got.append(ties) or int(ties[0]))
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
    again.forest.index.tail = 128
    again.set_state(state)
    a, b = kd.grow(600), again.grow(600)
    np.testing.assert_array_equal(a.parent, b.parent)
    np.testing.assert_array_equal(a.action, b.action)
