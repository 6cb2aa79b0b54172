"""The forest and Algorithm 1's growth, without Ray."""

import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.explorer import Explorer
from rrt_ray.tree import Forest, guidance, step_kernels
from tests.conftest import random_weights

METRICS = ["cosine_softmax_q", "euclidean_state"]


def add_child(forest, parent, action, state, obs, reward, terminated, truncated, probs, feature, version=0) -> int:
    """One edge through `Forest.add_children` (a batch of one)."""
    got = forest.add_children(np.array([parent]), np.array([action]), np.asarray(state, np.float64)[None],
                              np.asarray(obs, np.float32)[None], np.array([reward]), np.array([terminated]),
                              np.array([truncated]), np.asarray(probs, np.float32)[None],
                              np.asarray(feature, np.float32)[None], version)
    return int(got[0])


def nearest(forest, target, rng=None) -> int:
    got = forest.nearest_many(np.asarray(target)[None], rng or np.random.default_rng(0))
    return got[0] if got else -1


def make_explorer(env_id="MountainCar-v0", seed=0, **tree):
    cfg = Config(env={"id": env_id}, tree=tree)
    env = make_env(cfg.env)
    weights = random_weights(env.obs_dim, env.n_actions)
    return Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=seed, weights=weights)


def test_softmax_and_cosine_hand_values():
    p = guidance.softmax(np.array([0.0, np.log(3.0)]))
    np.testing.assert_allclose(p, [0.25, 0.75], rtol=1e-6)
    p2 = guidance.softmax(np.array([0.0, 2 * np.log(3.0)]), temperature=2.0)
    np.testing.assert_allclose(p2, [0.25, 0.75], rtol=1e-6)
    assert guidance.cosine(np.array([1.0, 0.0]), np.array([1.0, 1.0])) == pytest.approx(1 / np.sqrt(2))


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.parametrize("temperature", [1.0, 0.7])
def test_compiled_embedding_gives_the_guidance_values(metric, temperature, rng):
    """New nodes are embedded by `step_kernels.embed` (float64, stored float32); targets and re-embeddings by
    guidance's numpy: the same softmax(Q/tau) and features up to float32 rounding."""
    q = rng.normal(size=(50, 3)).astype(np.float32) * 4
    states = rng.uniform(-1, 1, size=(50, 2))
    low, high = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    probs = np.zeros((50, 3), np.float32)
    feats = np.zeros((50, 3 if metric == "cosine_softmax_q" else 2), np.float32)
    step_kernels.embed(q, states, temperature, metric == "cosine_softmax_q", low, high - low, probs, feats)
    np.testing.assert_allclose(probs, guidance.softmax(q, temperature), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(feats, guidance.features(metric, q, states, low, high), rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("metric", METRICS)
def test_nearest_equals_brute_force_argmax(metric, rng):
    n_actions, state_dim = 3, 2
    forest = Forest(state_dim=state_dim, obs_dim=2, n_actions=n_actions, metric=metric, capacity=16)
    low, high = np.zeros(state_dim), np.ones(state_dim)
    feats = []
    for i in range(300):  # forces several capacity doublings
        q = rng.normal(size=n_actions).astype(np.float32)
        state = rng.uniform(0, 1, size=state_dim)
        probs = guidance.softmax(q)
        f = guidance.features(metric, q[None], state[None], low, high)[0]
        feats.append(f)
        if i == 0:
            forest.add_root(state, state.astype(np.float32), probs, f)
        else:
            parent = int(rng.integers(i))
            untried = np.flatnonzero(~forest.tried[parent])
            if untried.size == 0:
                parent = 0
                untried = np.flatnonzero(~forest.tried[0]) if (~forest.tried[0]).any() else np.array([0])
            term = bool(rng.random() < 0.1)
            add_child(forest, parent, int(untried[0]), state, state, -1.0, term, False, probs, f)
    feats = np.array(feats)
    valid = forest.valid_mask()
    assert 0 < valid.sum() < forest.n_nodes  # both kinds present
    for _ in range(200):
        q = rng.normal(size=n_actions).astype(np.float32)
        s = rng.uniform(0, 1, size=state_dim)
        target = guidance.features(metric, q[None], s[None], low, high)[0]
        got = nearest(forest, target)
        want = guidance.brute_force_nearest(metric, feats, valid, target)
        assert valid[got]
        # ties aside, the same node; compare the scores to be robust to float32 ties
        if got != want:
            if metric == "cosine_softmax_q":
                assert guidance.cosine(feats[got], target) == pytest.approx(guidance.cosine(feats[want], target), abs=1e-6)
            else:
                assert np.sum((feats[got] - target) ** 2) == pytest.approx(np.sum((feats[want] - target) ** 2), abs=1e-5)


def test_no_valid_node_returns_minus_one():
    forest = Forest(state_dim=2, obs_dim=2, n_actions=2, metric="cosine_softmax_q")
    p = np.array([0.5, 0.5], np.float32)
    f = p / np.linalg.norm(p)
    forest.add_root(np.zeros(2), np.zeros(2, np.float32), p, f)
    add_child(forest, 0, 0, np.ones(2), np.ones(2), 1.0, True, False, p, f)
    add_child(forest, 0, 1, np.ones(2), np.ones(2), 1.0, False, True, p, f)
    assert not forest.valid_mask().any()
    assert forest.nearest_many(f[None], np.random.default_rng(0)) == []


@pytest.mark.parametrize("metric", METRICS)
@pytest.mark.parametrize("batch", [1, 8])
def test_growth_invariants(metric, batch):
    ex = make_explorer("CartPole-v1", metric=metric, rollout_k=5, n_samples=700, rollout_batch=batch)
    t = ex.grow(700)
    f = ex.forest
    assert len(t) == 700 and f.n_transitions == 700  # exactly N, never more
    children = f.parent[: f.n_nodes] >= 0
    pairs = np.stack([f.parent[: f.n_nodes][children], f.action[: f.n_nodes][children]], 1)
    assert len(np.unique(pairs, axis=0)) == len(pairs)  # no action tried twice from a node
    parents = f.parent[: f.n_nodes][children]
    assert not (f.terminated[parents] | f.truncated[parents]).any()  # never expanded past an episode's end
    # every transition is what the env does from the parent's restored state
    env = make_env(Config(env={"id": "CartPole-v1"}).env)
    for i in np.flatnonzero(children)[:200]:
        p = f.parent[i]
        res = env.step_from(f.state[p], int(f.elapsed[p]), int(f.action[i]))
        np.testing.assert_array_equal(res.state, f.state[i])
        assert res.terminated == f.terminated[i] and res.truncated == f.truncated[i]


def test_rollouts_are_at_most_k_steps():
    ex = make_explorer("MountainCar-v0", rollout_k=3, n_samples=500)
    sizes = []
    search = ex.forest.nearest_many

    def recording_search(targets, rng, exclude=()):
        sizes.append(ex.forest.n_nodes)
        return search(targets, rng, exclude)

    ex.forest.nearest_many = recording_search
    ex.grow(500)
    added = np.diff(sizes + [ex.forest.n_nodes])
    assert added.max() == 3 and added.min() >= 1 and added.sum() == 500 - (sizes[0] - 1)


def test_same_seed_same_forest_and_chunking_does_not_matter():
    a = make_explorer(seed=7, n_samples=900)
    b = make_explorer(seed=7, n_samples=900)
    c = make_explorer(seed=8, n_samples=900)
    ta = a.grow(900)
    parts = [b.grow(k) for k in (1, 250, 333, 316)]
    tc = c.grow(900)
    for name in ("obs", "action", "reward", "next_obs", "terminated"):
        got = np.concatenate([getattr(p, name) for p in parts])
        np.testing.assert_array_equal(getattr(ta, name), got)
    np.testing.assert_array_equal(a.forest.state[:901], b.forest.state[:901])
    assert not np.array_equal(ta.next_obs, tc.next_obs)


def test_several_roots_and_stats():
    ex = make_explorer("Acrobot-v1", n_roots=4, n_samples=300)
    ex.grow(300)
    s = ex.stats()
    assert s["tree/roots"] == 4 and s["tree/transitions"] == 300
    assert len(set(ex.reset_seeds)) == 4
    assert all(seed < 1_000_000 for seed in ex.reset_seeds)  # below the evaluation seeds
    assert s["tree/depth_max"] >= 1 and s["tree/distinct_states"] == 304


def test_distinct_states_are_counted_incrementally_as_np_unique_counts_them(rng):
    """Repeated states (MountainCar's left wall: x = -1.2, v = 0) count once, -0.0 as 0.0, also when the
    nodes arrive in chunks and after a restore."""
    f = Forest(state_dim=2, obs_dim=2, n_actions=3, metric="euclidean_state")
    pool = np.array([[-1.2, 0.0], [-1.2, -0.0], [0.5, 0.01], [0.1, -0.02]])
    f.add_root(pool[0], pool[0], np.full(3, 1 / 3), pool[0])
    for chunk in (1, 7, 50, 300):
        for state in pool[rng.integers(0, len(pool), chunk)] + rng.integers(0, 2, (chunk, 1)) * 0.25:
            add_child(f, 0, 0, state, state, -1.0, False, False, np.full(3, 1 / 3), state)
            f.tried[0] = False  # keep the root expandable
        assert f.distinct_states() == len(np.unique(f.state[: f.n_nodes], axis=0)) <= 8
    ex = make_explorer("MountainCar-v0", n_samples=600)
    ex.grow(600)
    twin = make_explorer("MountainCar-v0", n_samples=600)
    twin.set_state(ex.get_state())
    assert twin.forest.distinct_states() == ex.forest.distinct_states() == len(np.unique(ex.forest.state[:601], axis=0))


def test_reembed_after_new_weights_uses_new_q():
    ex = make_explorer("MountainCar-v0", n_samples=200)
    ex.grow(200)
    w2 = random_weights(2, 3, seed=5)
    ex.set_weights(3, w2)
    from rrt_ray.learner import NumpyQ

    n = ex.forest.n_nodes
    probs = guidance.softmax(NumpyQ(w2)(ex.forest.obs[:n]))
    np.testing.assert_allclose(ex.forest.probs[:n], probs, rtol=1e-5)
    assert ex.stats()["tree/reembeds"] == 1
    t = ex.grow(10)
    assert (t.weights_version == 3).all()


def test_bytes_per_node():
    ex = make_explorer("MountainCar-v0", n_samples=2000)
    ex.grow(2000)
    assert ex.stats()["tree/bytes_per_node"] <= 300


def test_ties_are_broken_uniformly_at_random():
    """Identical features: every valid node is equally near; argmax alone would always take node 0."""
    forest = Forest(state_dim=2, obs_dim=2, n_actions=2, metric="cosine_softmax_q")
    p = np.array([1.0, 0.0], np.float32)  # a saturated softmax
    forest.add_root(np.zeros(2), np.zeros(2, np.float32), p, p)
    for i in range(1, 10):
        add_child(forest, i - 1, 0, np.full(2, i), np.zeros(2), -1.0, False, False, p, p)
    rng = np.random.default_rng(0)
    picks = np.bincount([nearest(forest, p, rng) for _ in range(20_000)], minlength=10)
    assert forest.valid_mask().all()
    assert picks.min() > 0
    # chi-square against uniform over 10 nodes, 9 degrees of freedom: 27.9 is the 0.999 quantile
    expected = 20_000 / 10
    assert ((picks - expected) ** 2 / expected).sum() < 27.9
    assert forest.tied_searches == 20_000 and forest.tie_size_sum == 200_000


def test_expand_all_tries_every_action_and_counts_each_step():
    ex = make_explorer("MountainCar-v0", rollout_k=4, n_samples=600, expand="all")
    t = ex.grow(600)
    f = ex.forest
    assert len(t) == 600 and ex.env_steps == 600 and f.n_transitions == 600
    children = np.bincount(f.parent[: f.n_nodes][f.parent[: f.n_nodes] >= 0], minlength=f.n_nodes)
    expanded = children > 0
    # every expanded node tried all 3 actions, except possibly the one the budget cut short
    assert (children[expanded] == 3).sum() >= expanded.sum() - 1
    # each child is the env's own step from its parent's restored state
    env = ex.env
    for i in range(1, f.n_nodes, 37):
        p = f.parent[i]
        np.testing.assert_array_equal(env.step_from(f.state[p], int(f.elapsed[p]), int(f.action[i])).state, f.state[i])


def test_a_uniform_rollout_ignores_the_guide_among_the_untried_actions():
    """pick_actions: softmax(Q/tau) renormalised over the untried actions, or uniform over them where flagged."""
    probs = np.array([[0.98, 0.01, 0.01]] * 2, np.float32)
    tried = np.array([[False, False, False], [True, False, False]])
    u = np.random.default_rng(0).random(6000)
    picks = {}
    for flag in (False, True):
        for node in (0, 1):
            out = np.zeros(len(u), np.int64)
            step_kernels.pick_actions(probs, tried, np.full(len(u), node), u, np.full(len(u), flag), out)
            picks[flag, node] = np.bincount(out, minlength=3) / len(u)
    np.testing.assert_allclose(picks[False, 0], [0.98, 0.01, 0.01], atol=0.01)
    np.testing.assert_allclose(picks[True, 0], [1 / 3] * 3, atol=0.02)
    np.testing.assert_allclose(picks[False, 1], [0, 0.5, 0.5], atol=0.02)  # the tried action is never picked
    np.testing.assert_allclose(picks[True, 1], [0, 0.5, 0.5], atol=0.02)


def test_uniform_share_draws_the_share_of_rollouts_and_nothing_at_zero():
    guided = make_explorer("MountainCar-v0", rollout_k=4, n_samples=400, temperature=0.05)
    again = make_explorer("MountainCar-v0", rollout_k=4, n_samples=400, temperature=0.05, uniform_share=0.0)
    np.testing.assert_array_equal(guided.grow(400).action, again.grow(400).action)  # share 0: the paper's stream
    mixed = make_explorer("MountainCar-v0", rollout_k=4, n_samples=4000, temperature=0.05, uniform_share=0.5)
    flags = []
    while len(flags) < 400:
        mixed._start_rollouts(1)
        flags.append(mixed._active.pop()[2])
    assert 0.4 < np.mean(flags) < 0.6


def test_expand_one_keeps_the_paper_single_action_per_step():
    ex = make_explorer("MountainCar-v0", rollout_k=4, n_samples=300, expand="one")
    ex.grow(300)
    f = ex.forest
    children = np.bincount(f.parent[: f.n_nodes][f.parent[: f.n_nodes] >= 0], minlength=f.n_nodes)
    assert children.max() <= 3 and (children == 1).sum() > (children == 3).sum()


def test_transition_ids_link_children_to_parents():
    ex = make_explorer("MountainCar-v0", n_samples=300, n_roots=3)
    t = ex.grow(300)
    ids = set(t.node.tolist())
    assert len(ids) == 300
    roots = {int(ex.forest.id_base + i) for i in np.flatnonzero(ex.forest.parent[: ex.forest.n_nodes] < 0)}
    assert set(t.parent.tolist()) <= ids | roots


def _path_depths(f) -> np.ndarray:
    """Edges from each node to its root, by walking the parent index (not the forest's own counters)."""
    depth = np.zeros(f.n_nodes, np.int64)
    for i in range(f.n_nodes):
        j = i
        while f.parent[j] >= 0:
            j = f.parent[j]
            depth[i] += 1
    return depth


def test_step_count_is_the_depth_below_the_root():
    """step_from is handed the forest's elapsed count; it must be the number of steps since the reset."""
    ex = make_explorer("CartPole-v1", rollout_k=5, n_samples=400, n_roots=2)
    ex.grow(400)
    f = ex.forest
    np.testing.assert_array_equal(f.elapsed[: f.n_nodes], _path_depths(f))


def test_a_small_time_limit_truncates_as_gymnasium_does():
    """env.max_episode_steps 6: each node's truncated/terminated flags and state match gym.make's TimeLimit,
    replaying the node's action path from its root's state in a fresh Gymnasium env."""
    import gymnasium as gym

    limit = 6
    cfg = Config(env={"id": "CartPole-v1", "max_episode_steps": limit}, tree={"rollout_k": 5, "n_samples": 600})
    env = make_env(cfg.env)
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=0, weights=random_weights(env.obs_dim, env.n_actions))
    ex.grow(600)
    f = ex.forest
    depth = _path_depths(f)
    assert depth.max() == limit and f.truncated[: f.n_nodes].any()  # the limit is reached, never passed
    ref = gym.make("CartPole-v1", max_episode_steps=limit)
    for i in range(f.n_nodes):
        path = []
        j = i
        while f.parent[j] >= 0:
            path.append(int(f.action[j]))
            j = f.parent[j]
        ref.reset(seed=0)
        ref.unwrapped.state = np.array(f.state[j], dtype=np.float64)  # the root's hidden state
        terminated = truncated = False
        for a in reversed(path):
            assert not (terminated or truncated)
            _, _, terminated, truncated, _ = ref.step(a)
        if path:
            np.testing.assert_allclose(ref.unwrapped.state, f.state[i], rtol=1e-6, atol=1e-6)
            assert (terminated, truncated) == (bool(f.terminated[i]), bool(f.truncated[i])), f"node {i}, depth {depth[i]}"


@pytest.mark.parametrize("rollout_batch,search", [(1, "exact"), (8, "exact"), (8, "kdtree")])
def test_skip_revisits_expands_each_state_once_and_resets_roots_when_exhausted(rollout_batch, search):
    """tree.revisits = skip on a grid (SparseKeyDoor: 270 reachable states): a node whose state an earlier node
    holds is flagged, never expanded and never valid; every other node's state is new; once the grid is exhausted
    the forest resets fresh roots; a checkpoint restores the flags and the set of known states."""
    common = dict(metric="euclidean_state", expand="all", n_samples=4000, rollout_batch=rollout_batch, search=search)
    ex = make_explorer("SparseKeyDoor-v0", revisits="skip", **common)
    ex.grow(4000)
    f, n = ex.forest, ex.forest.n_nodes
    fresh = ~f.revisit[:n]
    assert len(np.unique(f.state[:n][fresh], axis=0)) == fresh.sum() == f.distinct_states()
    grown = f.revisit[:n] & (f.parent[:n] >= 0)  # a fresh root may repeat a state: it is still expanded
    assert not np.isin(np.flatnonzero(grown), f.parent[:n]).any()  # a revisit child has no children
    assert not (f.valid_mask() & f.revisit[:n]).any()
    assert ex.extra_roots >= 1 and f.distinct_states() >= 250  # the grid is (nearly) exhausted
    plain = make_explorer("SparseKeyDoor-v0", **common)
    plain.grow(4000)
    assert plain.forest.distinct_states() < f.distinct_states() and not plain.forest.revisit[:n].any()
    twin = make_explorer("SparseKeyDoor-v0", revisits="skip", **common)
    twin.set_state(ex.get_state())
    ex.grow(500), twin.grow(500)
    np.testing.assert_array_equal(twin.forest.revisit[: twin.forest.n_nodes], ex.forest.revisit[: ex.forest.n_nodes])
    np.testing.assert_array_equal(twin.forest.state[: twin.forest.n_nodes], ex.forest.state[: ex.forest.n_nodes])


@pytest.mark.parametrize("env_id", ["MountainCar-v0", "Acrobot-v1"])
def test_inert_try_rate_changes_nothing_where_every_action_moves_the_state(env_id):
    """tree.inert_try_rate skips only actions that never moved a state; in the paper envs each does at the first
    node, so the forest and its random stream are those of rate 1."""
    common = dict(metric="euclidean_state", expand="all", revisits="skip", n_samples=900, rollout_batch=4)
    forests = []
    for rate in (1.0, 0.125):
        ex = make_explorer(env_id, inert_try_rate=rate, **common)
        ex.grow(900)
        forests.append(ex.forest)
    assert ex._moved_any.all()  # the rate-0.125 forest did track its actions
    n = forests[0].n_nodes
    assert forests[1].n_nodes == n
    np.testing.assert_array_equal(forests[0].state[:n], forests[1].state[:n])
    np.testing.assert_array_equal(forests[0].tried[:n], forests[1].tried[:n])
