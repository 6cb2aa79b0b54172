"""The MiniGrid adapter (rrt_ray/envs/minigrid.py): its compact state restores a node exactly (checked against
straight gym.make rollouts), the batched step equals MiniGrid's, bounds, registration only on demand, and the
one-line error without the optional package."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from rrt_ray.config import Config, ConfigError, build_config
from rrt_ray.envs import get_spec, make_env, registry

IDS = ["MiniGrid-DoorKey-5x5-v0", "MiniGrid-DoorKey-8x8-v0", "MiniGrid-FourRooms-v0"]


@pytest.fixture
def mg():
    return pytest.importorskip("minigrid")


def test_importing_rrt_ray_does_not_import_minigrid():
    code = ("import sys, rrt_ray, rrt_ray.envs, rrt_ray.config; rrt_ray.config.build_config({}); "
            "assert 'minigrid' not in sys.modules, 'imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_missing_package_is_one_config_error_line(monkeypatch):
    name = "MiniGrid-DoorKey-5x5-v0"
    monkeypatch.setitem(sys.modules, "minigrid", None)  # `import minigrid` now fails as if not installed
    monkeypatch.delitem(sys.modules, "rrt_ray.envs.minigrid", raising=False)
    monkeypatch.delitem(registry._REGISTRY, name, raising=False)
    monkeypatch.delitem(registry._CHECKED, name, raising=False)
    with pytest.raises(ConfigError) as err:
        build_config({"env": {"id": name}})
    assert str(err.value) == (f"env.id={name!r}: needs the optional package minigrid: pip install -e \".[minigrid]\"")


@pytest.mark.parametrize("env_id", IDS)
def test_registered_on_demand(mg, env_id):
    spec = get_spec(env_id)
    assert spec.deterministic and spec.goal_on_termination and spec.reward_range == (0.0, 1.0)
    env = make_env(Config(env={"id": env_id}).env)
    assert env.state_dim == spec.state_dim == (4 if "FourRooms" in env_id else 8)
    assert env.max_episode_steps == {"MiniGrid-DoorKey-5x5-v0": 250, "MiniGrid-DoorKey-8x8-v0": 640,
                                     "MiniGrid-FourRooms-v0": 100}[env_id]
    assert env.obs_dim == {"MiniGrid-DoorKey-5x5-v0": 68, "MiniGrid-DoorKey-8x8-v0": 257,
                           "MiniGrid-FourRooms-v0": 871}[env_id] == env.env.observation_space.shape[0]
    assert env.batched and env.n_actions == 7


def _rollouts(env_id, env, seeds, rng):
    """Two episodes at a time, step by step in turn through one adapter (its grid switches seed each step),
    each step restored from the stored state, against straight gym.make rollouts. Returns the states seen."""
    seen = []
    for pair in zip(seeds[::2], seeds[1::2]):
        refs = [gym.make(env_id) for _ in pair]
        for ref, seed in zip(refs, pair):
            ref.reset(seed=seed)
        live = [[ref, *env.reset(seed), 0] for ref, seed in zip(refs, pair)]
        while live:
            for ep in list(live):
                ref, state, _, elapsed = ep
                a = int(rng.choice(7, p=[0.2, 0.2, 0.3, 0.1, 0.05, 0.1, 0.05]))
                _, r, term, trunc, _ = ref.step(a)
                res = env.step_from(state.copy(), elapsed, a)
                u = ref.unwrapped
                assert (r, term, trunc and not term) == (res.reward, res.terminated, res.truncated)
                assert (*map(int, u.agent_pos), u.agent_dir) == tuple(int(v) for v in res.state[1:4])
                if env.keyed:
                    assert (u.carrying is not None) == bool(res.state[4])
                    np.testing.assert_array_equal(u.grid.encode(), env.env.grid.encode())  # key and door too
                np.testing.assert_array_equal(env.observe(res.state), res.obs)
                assert np.all(res.state >= env.state_low) and np.all(res.state <= env.state_high)
                seen.append((res.state, elapsed + 1))
                ep[1], ep[3] = res.state, elapsed + 1
                if term or trunc:
                    live.remove(ep)
    return seen


@pytest.mark.parametrize("env_id", IDS)
def test_restored_states_step_like_gymnasium(mg, env_id):
    env = make_env(Config(env={"id": env_id}).env)
    rng = np.random.default_rng(0)
    seen = _rollouts(env_id, env, [0, 1, 2, 3] if "5x5" in env_id else [0, 1], rng)
    states = np.array([s for s, _ in seen])
    if "5x5" in env_id:  # the rollouts did pick the key up and open the door: those paths were compared too
        assert states[:, 4].max() == 1.0 and states[:, 7].min() == 0.0


@pytest.mark.parametrize("env_id", IDS)
def test_step_many_equals_step_from_row_by_row(mg, env_id):
    env = make_env(Config(env={"id": env_id}).env)
    rng = np.random.default_rng(1)
    seen = _rollouts(env_id, env, [5, 6], rng)
    states = np.array([s for s, _ in seen])
    elapsed = np.array([e for _, e in seen]) - 1
    for _ in range(2):
        actions = rng.integers(7, size=len(states))
        batch = env.step_many(states, elapsed, actions)
        for i in range(0, len(states), 3):
            one = env.step_from(states[i], int(elapsed[i]), int(actions[i]))
            np.testing.assert_array_equal(batch.state[i], one.state)
            np.testing.assert_array_equal(batch.obs[i], one.obs)
            assert (batch.reward[i], batch.terminated[i], batch.truncated[i]) == (one.reward, one.terminated,
                                                                                   one.truncated)


def test_observation_is_the_state_fully_observed(mg):
    env = make_env(Config(env={"id": "MiniGrid-DoorKey-5x5-v0"}).env)
    state, obs = env.reset(0)
    planes, tail = obs[:63].reshape(7, 3, 3), obs[63:]
    lay = env.layout(0)
    np.testing.assert_array_equal(planes[0], lay.wall[1:-1, 1:-1])
    assert planes[1, lay.goal[0] - 1, lay.goal[1] - 1] == 1.0 and planes[1].sum() == 1.0
    assert planes[2, lay.door[0] - 1, lay.door[1] - 1] == 1.0  # locked
    assert planes[5, int(state[5]) - 1, int(state[6]) - 1] == 1.0  # key on the floor
    assert planes[6, int(state[1]) - 1, int(state[2]) - 1] == 1.0 and planes[6].sum() == 1.0  # agent
    assert tail[int(state[3])] == 1.0 and tail[:4].sum() == 1.0 and tail[4] == 0.0


def test_random_targets_use_the_roots_layouts(mg):
    env = make_env(Config(env={"id": "MiniGrid-DoorKey-8x8-v0"}).env)
    for seed in (11, 22, 33):
        env.reset(seed)
    s = env.sample_states(300, np.random.default_rng(0))
    assert set(s[:, 0].tolist()) == {11.0, 22.0, 33.0}
    assert np.all(s >= env.state_low) and np.all(s <= env.state_high)
    assert env.observe_many(s).shape == (300, 257)


def test_test_starts_and_training_layouts(mg):
    """Layouts (grid.encode) over training seeds against the first test seeds (eval.seed_base + i)."""
    def layouts(env_id, seeds):
        env = make_env(Config(env={"id": env_id}).env)
        return [env.layout(s).enc.tobytes() for s in seeds]

    train, test = range(0, 300), range(1_000_000, 1_000_020)
    assert len(set(layouts("MiniGrid-DoorKey-5x5-v0", train))) == 6  # every test layout is a training one
    four_train = set(layouts("MiniGrid-FourRooms-v0", train))
    assert not four_train & set(layouts("MiniGrid-FourRooms-v0", test))  # a new layout for every seed


def test_shortest_path_by_bfs(mg):
    env = make_env(Config(env={"id": "MiniGrid-DoorKey-5x5-v0"}).env)
    state, _ = env.reset(1_000_000)
    k = env.shortest_steps(state)
    assert 7 <= k <= 14 and env.shortest_steps(state, limit=k - 1) is None


def test_tiny_rrt_run(mg, tmp_path):
    from rrt_ray.arms.run import run

    cfg = build_config({}, {"run.arms": ["rrt"], "run.out_dir": str(tmp_path), "env.id": "MiniGrid-DoorKey-5x5-v0",
                            "guide.pool_size": 0, "tree.metric": "euclidean_state", "tree.expand": "all",
                            "tree.n_samples": 300, "network.hidden": [32], "learner.updates": 40,
                            "learner.eval_every": 20, "learner.batch_size": 32, "eval.episodes": 3,
                            "eval.validation_episodes": 3})
    _, summary = run(cfg, tmp_path / "run")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 300 and 0.0 <= arm["selected_success_rate"] <= 1.0


def test_adapter_env_plays_minigrid_fully_observed(mg):
    from gymnasium.utils.env_checker import check_env

    from rrt_ray.envs.gym_env import AdapterEnv

    env = AdapterEnv("MiniGrid-DoorKey-5x5-v0")
    check_env(env, skip_render_check=True)
    ref = gym.make("MiniGrid-DoorKey-5x5-v0")
    obs, _ = env.reset(seed=3)
    ref.reset(seed=3)
    assert obs.shape == (68,) and env.observation_space.contains(obs)
    rng = np.random.default_rng(0)
    done = False
    while not done:
        a = int(rng.integers(7))
        obs, r, term, trunc, _ = env.step(a)
        _, ref_r, ref_term, ref_trunc, _ = ref.step(a)
        assert (r, term, trunc) == (ref_r, ref_term, ref_trunc and not ref_term)
        done = term or trunc


@pytest.mark.parametrize("env_id", ["MiniGrid-DoorKey-5x5-v0", "MiniGrid-FourRooms-v0"])
def test_lockstep_forest_equals_one_at_a_time(mg, env_id):
    from tests.unit.test_sparse_envs import lockstep_equals_one_at_a_time

    lockstep_equals_one_at_a_time(env_id)


def test_render_refuses_an_env_whose_policy_sees_the_adapters_observation(tmp_path):
    """Gymnasium's MiniGrid observes a partial dict view; the policy acts on the full state: one clear line, not a
    TypeError mid-episode."""
    from rrt_ray.config import ConfigError
    from rrt_ray.evaluation.render import check_render

    with pytest.raises(ConfigError, match=r"Gymnasium's env observes a Dict, the policy the adapter's \d+ values"):
        check_render("MiniGrid-DoorKey-5x5-v0", tmp_path / "x.png")


def _inert_explorer(env_id, rate, n, seed=0, **tree):
    """An explorer that learns which actions are inert (tree.inert_actions learnt) unless told otherwise."""
    from rrt_ray.explorer import Explorer

    tree = {"inert_actions": "learnt", **tree}
    cfg = Config(env={"id": env_id}, tree=dict(metric="euclidean_state", expand="all", revisits="skip", n_samples=n,
                                                 n_roots=2, inert_try_rate=rate, **tree))
    return Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=seed, weights=None)


def _children_by_action(f):
    kids = f.parent[: f.n_nodes] >= 0
    return np.bincount(f.action[: f.n_nodes][kids], minlength=f.n_actions)


def test_inert_actions_are_stepped_at_their_rate_and_the_budget_goes_to_new_states(mg):
    """FourRooms' pickup, drop, toggle and done never change a state. At tree.inert_try_rate 0 each is stepped
    once (at the first node, before anything is known), then marked tried with no env step; every step is still
    one transition, the forest holds more distinct states than the plain expand-all forest of the same budget,
    and a node with nothing left to try is never chosen again."""
    n = 6000
    plain, never = _inert_explorer("MiniGrid-FourRooms-v0", 1.0, n), _inert_explorer("MiniGrid-FourRooms-v0", 0.0, n)
    for ex in (plain, never):
        assert len(ex.grow(n)) == n and ex.env_steps == n == ex.forest.n_transitions
    f = never.forest
    np.testing.assert_array_equal(never._moved_any, [True, True, True, False, False, False, False])
    np.testing.assert_array_equal(_children_by_action(f)[3:], [1, 1, 1, 1])
    assert f.tried[: f.n_nodes][f.parent[: f.n_nodes] >= 0].sum() > (f.parent[: f.n_nodes] >= 0).sum()  # marked
    spent = f.tried[: f.n_nodes].all(axis=1)
    assert not (f.valid_mask() & spent).any()
    assert f.distinct_states() > 1.6 * plain.forest.distinct_states()
    some = _inert_explorer("MiniGrid-FourRooms-v0", 0.25, n)
    some.grow(n)
    by_action = _children_by_action(some.forest)
    assert 0.2 < by_action[3:].mean() / by_action[:3].mean() < 0.3  # each inert action a quarter as often


def test_a_rare_effect_is_found_and_then_tried_everywhere(mg):
    """DoorKey-5x5: pickup and toggle change the state only facing the key or the door, yet at rate 0.125 the
    forest finds both, and from then on tries them at every expanded node; only done stays inert. A checkpoint
    carries what was learnt: a restored twin grows the same forest."""
    ex = _inert_explorer("MiniGrid-DoorKey-5x5-v0", 0.125, 6000)
    ex.grow(6000)
    np.testing.assert_array_equal(ex._moved_any, [True] * 6 + [False])
    assert ex.stats()["tree/goal_transitions"] > 0
    twin = _inert_explorer("MiniGrid-DoorKey-5x5-v0", 0.125, 6000)
    twin.set_state(ex.get_state())
    ex.grow(1000), twin.grow(1000)
    n = ex.forest.n_nodes
    np.testing.assert_array_equal(twin.forest.state[:n], ex.forest.state[:n])
    np.testing.assert_array_equal(twin.forest.tried[:n], ex.forest.tried[:n])


def test_skip_inert_keeps_moving_actions_and_moves_the_rollout_to_a_kept_one(mg):
    ex = _inert_explorer("MiniGrid-FourRooms-v0", 0.0, 100)
    ex._stepped_any[:] = True
    ex._moved_any[:] = [True, False, True, False, False, False, False]
    node = ex.forest.n_nodes - 1
    ex.forest.tried[node] = False
    kept, action = ex._skip_inert(node, [1, 0, 2, 3, 4, 5, 6], 1)  # the sampled action (1) is inert
    assert sorted(kept) == [0, 2] and action == kept[0]
    np.testing.assert_array_equal(ex.forest.tried[node], [False, True, False, True, True, True, True])
    ex._moved_any[:] = False
    ex.forest.tried[node] = False
    assert ex._skip_inert(node, list(range(7)), 0) == ([], -1) and ex.forest.tried[node].all()
    assert not ex.forest.valid_mask()[node]


def test_an_action_found_to_move_is_tried_at_every_node_that_skipped_it(mg):
    """DoorKey-8x8 at rate 0.125: pickup moves a state only facing the key, so nodes expanded before the forest
    first picks a key up skip it. Once it moves, those nodes get it back (untried, valid again): at the end no
    node has tried an action that moved somewhere without a child for it, and the restored twin agrees."""
    ex = _inert_explorer("MiniGrid-DoorKey-8x8-v0", 0.125, 20000)
    ex.grow(20000)
    f, n = ex.forest, ex.forest.n_nodes
    assert ex._moved_any[3]  # pickup
    kids = np.flatnonzero(f.parent[:n] >= 0)
    has_child = np.zeros((n, f.n_actions), bool)
    has_child[f.parent[kids], f.action[kids]] = True
    moving = np.flatnonzero(ex._moved_any)
    assert not (f.tried[:n][:, moving] & ~has_child[:, moving]).any()
    assert all(not ex._skipped[a] for a in moving) and ex._skipped[6]  # done: still skipped where it was
    twin = _inert_explorer("MiniGrid-DoorKey-8x8-v0", 0.125, 20000)
    twin.set_state(ex.get_state())
    ex.grow(2000), twin.grow(2000)
    np.testing.assert_array_equal(twin.forest.state[: ex.forest.n_nodes], ex.forest.state[: ex.forest.n_nodes])


def test_nodes_given_back_an_action_start_the_next_rollouts(mg):
    """_reopen: a node that skipped an action which then moved a state is untried in it again, valid, and the
    next rollout starts there (not wherever a random target leads); a checkpoint carries the queue."""
    ex = _inert_explorer("MiniGrid-FourRooms-v0", 0.0, 2000)
    ex.grow(2000)
    f = ex.forest
    node = int(ex._skipped[3][-1])  # pickup: skipped at this node (it never moves a FourRooms state)
    assert f.tried[node, 3] and not ex._pending
    ex._active.clear()
    ex._reopen(np.array([3]))
    assert not f.tried[node, 3] and f.valid_mask()[node] and node in ex._pending and not ex._skipped[3]
    first = ex._pending[0]
    twin = _inert_explorer("MiniGrid-FourRooms-v0", 0.0, 2000)
    twin.set_state(ex.get_state())
    assert list(twin._pending) == list(ex._pending) and twin._skipped == ex._skipped
    ex._start_rollouts(1)
    assert len(ex._active) == 1 and ex._active[0][0] == first and first not in ex._pending


def test_declared_inert_actions_are_minigrids_own_no_ops(mg):
    """The adapter's inert_actions change no state under MiniGrid's own step (FourRooms: pickup, drop, toggle,
    done; DoorKey: done), from every state of a grown forest; each other action changes some of them."""
    for env_id, declared in (("MiniGrid-FourRooms-v0", (3, 4, 5, 6)), ("MiniGrid-DoorKey-5x5-v0", (6,))):
        ex = _inert_explorer(env_id, 1.0, 3000)
        ex.grow(3000)
        assert ex.env.inert_actions == declared
        f = ex.forest
        for node in range(0, f.n_nodes, 7):
            for a in declared:
                res = ex.env.step_from(f.state[node], int(f.elapsed[node]), a)
                np.testing.assert_array_equal(res.state, f.state[node])
        kids = np.flatnonzero(f.parent[: f.n_nodes] >= 0)
        moved = (f.state[kids] != f.state[f.parent[kids]]).any(axis=1)
        assert set(np.unique(f.action[kids][moved]).tolist()) == set(range(7)) - set(declared)


def test_declared_inert_actions_skip_only_those_and_nothing_is_learnt(mg):
    """tree.inert_actions declared (the default): DoorKey-8x8 at rate 0 never steps done, and steps pickup, drop
    and toggle at every expanded node, so the rare door toggle cannot be skipped before it is found; nothing is
    tracked or given back. FourRooms at rate 0 never steps its four no-ops."""
    ex = _inert_explorer("MiniGrid-DoorKey-8x8-v0", 0.0, 20000, inert_actions="declared")
    ex.grow(20000)
    f, n = ex.forest, ex.forest.n_nodes
    kids = np.flatnonzero(f.parent[:n] >= 0)
    has_child = np.zeros((n, f.n_actions), bool)
    has_child[f.parent[kids], f.action[kids]] = True
    assert not has_child[:, 6].any() and f.tried[:n, 6][f.tried[:n, :6].any(axis=1)].all()
    assert not (f.tried[:n, :6] & ~has_child[:, :6]).any()  # tried = stepped, for every other action
    assert not ex._stepped_any.any() and not any(ex._skipped) and not ex._pending
    rooms = _inert_explorer("MiniGrid-FourRooms-v0", 0.0, 3000, inert_actions="declared")
    rooms.grow(3000)
    np.testing.assert_array_equal(_children_by_action(rooms.forest)[3:], [0, 0, 0, 0])
    assert len(rooms.forest.transitions(0)) == 3000 == rooms.env_steps
