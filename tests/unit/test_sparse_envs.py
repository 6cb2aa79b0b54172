"""The package's own sparse tasks (rrt_ray/envs/sparse.py): exact restore, batched = one at a time, bounds,
registration, the BFS optimum, and a tiny rrt run on each."""

import gymnasium as gym
import numpy as np
import pytest

from rrt_ray.config import Config, build_config
from rrt_ray.envs import get_spec, make_env, registered_ids
from rrt_ray.envs.sparse import KD_STARTS, KD_WALL, KeyDoor, PointMaze

IDS = ["SparsePointMaze-v0", "SparseKeyDoor-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_registered_as_deterministic_goal_tasks(env_id):
    assert env_id in registered_ids()
    spec = get_spec(env_id)
    assert spec.deterministic and spec.goal_on_termination and spec.reward_range is not None
    env = make_env(Config(env={"id": env_id}).env)
    assert env.batched and env.max_episode_steps == 200 == gym.spec(env_id).max_episode_steps


@pytest.mark.parametrize("env_id", IDS)
def test_restored_states_step_like_gymnasium(env_id):
    """Random action sequences, each step restored from the stored state, against one straight gym.make rollout."""
    ours = make_env(Config(env={"id": env_id}).env)
    rng = np.random.default_rng(0)
    for seed in range(5):
        ref = gym.make(env_id)
        obs, _ = ref.reset(seed=seed)
        state, our_obs = ours.reset(seed)
        np.testing.assert_array_equal(obs, our_obs)
        elapsed, done = 0, False
        while not done:
            a = int(rng.integers(4))
            obs, r, term, trunc, _ = ref.step(a)
            res = ours.step_from(state.copy(), elapsed, a)
            np.testing.assert_array_equal(obs, res.obs)
            np.testing.assert_array_equal(ref.unwrapped.state, res.state)
            assert (r, term, trunc) == (res.reward, res.terminated, res.truncated)
            np.testing.assert_array_equal(ours.observe(res.state), obs)
            assert np.all(res.state >= ours.state_low) and np.all(res.state <= ours.state_high)
            state, elapsed, done = res.state, elapsed + 1, term or trunc
        assert elapsed <= 200


@pytest.mark.parametrize("env_id", IDS)
def test_step_many_equals_step_from_row_by_row(env_id):
    env = make_env(Config(env={"id": env_id}).env)
    rng = np.random.default_rng(1)
    states = np.stack([env.reset(s)[0] for s in range(64)])
    if env_id == "SparseKeyDoor-v0":  # every free cell, with and without the key, the door's neighbours too
        free = np.argwhere(~KD_WALL)
        states = np.array([(r, c, k) for r, c in free for k in (0.0, 1.0)], np.float64)
    else:
        states = np.concatenate((states, rng.uniform(0, 1, size=(400, 2)), [(0.49, 0.25), (0.49, 0.1), (0.9, 0.88)]))
    for _ in range(3):
        actions = rng.integers(4, size=len(states))
        elapsed = rng.integers(0, 200, size=len(states))
        batch = env.step_many(states, elapsed, actions)
        for i in range(len(states)):
            one = env.step_from(states[i], int(elapsed[i]), int(actions[i]))
            np.testing.assert_array_equal(batch.state[i], one.state)
            np.testing.assert_array_equal(batch.obs[i], one.obs)
            assert (batch.reward[i], batch.terminated[i], batch.truncated[i]) == (
                one.reward, one.terminated, one.truncated)
        states = batch.state


def test_point_maze_walls_pass_only_through_doorways():
    env = make_env(Config(env={"id": "SparsePointMaze-v0"}).env)
    right = 1
    assert env.step_from(np.array([0.49, 0.10]), 0, right).state.tolist() == [0.49, 0.10]  # wall
    assert env.step_from(np.array([0.49, 0.25]), 0, right).state[0] == pytest.approx(0.515)  # doorway
    assert env.step_from(np.array([0.49, 0.281]), 0, right).state[0] == 0.49  # just past the doorway's edge
    assert env.step_from(np.array([0.99, 0.50]), 0, right).state[0] == 0.99  # the edge blocks
    there = env.step_from(env.step_from(np.array([0.3, 0.3]), 0, right).state, 1, 3).state
    assert there.tolist() == [0.3, 0.3]  # and back: the very same float (positions on a 1e-6 lattice)
    end = env.step_from(np.array([0.89, 0.95]), 0, right)
    assert end.terminated and end.reward == -1.0


def test_key_door_needs_the_key():
    env = make_env(Config(env={"id": "SparseKeyDoor-v0"}).env)
    right = 1
    assert env.step_from(np.array([9.0, 10.0, 0.0]), 0, right).state.tolist() == [9.0, 10.0, 0.0]  # locked
    assert env.step_from(np.array([9.0, 10.0, 1.0]), 0, right).state.tolist() == [9.0, 11.0, 1.0]  # opens
    assert env.step_from(np.array([1.0, 2.0, 0.0]), 0, 3).state.tolist() == [1.0, 1.0, 1.0]  # picks the key up
    end = env.step_from(np.array([1.0, 20.0, 1.0]), 0, right)
    assert end.terminated and end.reward == 1.0
    assert env.step_from(np.array([1.0, 19.0, 1.0]), 0, right).reward == 0.0  # sparse: nothing before the goal


def test_shortest_paths_by_bfs():
    # start -> key (1,1) -> door (9,11) -> goal (1,21): |start - key| + 18 + 18
    assert KeyDoor.shortest_steps((5.0, 7.0, 0.0)) == 4 + 6 + 36
    assert KeyDoor.shortest_steps((9.0, 10.0, 0.0)) == 8 + 9 + 36
    assert KeyDoor.shortest_steps((9.0, 11.0, 1.0)) == 18
    assert sorted({KeyDoor.shortest_steps((r, c, 0.0)) for r, c in KD_STARTS}) == list(range(46, 54))
    # 0.25 -> 0.9 on each axis is 26 moves of 0.025, through the doorways at 0.25 (x = 0.5) and 0.75 (y = 0.5)
    assert PointMaze.shortest_steps((0.25, 0.25)) == 52
    assert PointMaze.shortest_steps((0.25, 0.25), limit=51) is None


@pytest.mark.parametrize("env_id", IDS)
def test_random_targets_lie_inside_the_bounds(env_id):
    env = make_env(Config(env={"id": env_id}).env)
    s = env.sample_states(500, np.random.default_rng(0))
    assert np.all(s >= env.state_low) and np.all(s <= env.state_high)
    assert env.observe_many(s).shape == (500, env.obs_dim)


@pytest.mark.parametrize("env_id", IDS)
def test_tiny_rrt_run(env_id, tmp_path):
    from rrt_ray.arms.run import run

    cfg = build_config({}, {"run.arms": ["rrt"], "run.out_dir": str(tmp_path), "env.id": env_id,
                            "guide.pool_size": 0, "tree.metric": "euclidean_state", "tree.expand": "all",
                            "tree.n_samples": 300, "network.hidden": [32], "learner.updates": 40,
                            "learner.eval_every": 20, "learner.batch_size": 32, "eval.episodes": 3,
                            "eval.validation_episodes": 3})
    _, summary = run(cfg, tmp_path / "run")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 300
    assert 0.0 <= arm["selected_success_rate"] <= 1.0


@pytest.mark.parametrize("env_id", IDS + ["CartPole-v1"])
def test_adapter_env_is_a_gymnasium_env_with_the_adapters_observation(env_id):
    from gymnasium.utils.env_checker import check_env

    from rrt_ray.envs.gym_env import AdapterEnv

    env = AdapterEnv(env_id)
    check_env(env, skip_render_check=True)
    ref = gym.make(env_id)
    obs, _ = env.reset(seed=7)
    ref_obs, _ = ref.reset(seed=7)
    np.testing.assert_array_equal(obs, ref_obs)
    rng = np.random.default_rng(0)
    done = False
    while not done:
        a = int(rng.integers(env.action_space.n))
        obs, r, term, trunc, _ = env.step(a)
        ref_obs, ref_r, ref_term, ref_trunc, _ = ref.step(a)
        np.testing.assert_array_equal(obs, ref_obs)
        assert (r, term, trunc) == (ref_r, ref_term, ref_trunc)
        done = term or trunc


def lockstep_equals_one_at_a_time(env_id: str, n: int = 600) -> None:
    """rollout_batch > 1 through step_many grows the same forest as stepping each rollout with step_from."""
    from rrt_ray.explorer import Explorer
    from tests.conftest import random_weights

    cfg = Config(env={"id": env_id}, tree={"n_samples": n, "rollout_batch": 8, "expand": "all"})
    env = make_env(cfg.env)
    w = random_weights(env.obs_dim, env.n_actions, hidden=(16,))
    fast = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=5, weights=w)
    slow = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=5, weights=w)
    assert fast._batched
    slow._batched = False
    for ex in (fast, slow):
        ex.grow(n)
    a, b = fast.forest, slow.forest
    assert a.n_nodes == b.n_nodes
    for name in ("parent", "action", "terminated", "truncated", "elapsed", "tried", "state", "obs", "reward"):
        np.testing.assert_array_equal(getattr(a, name)[:a.n_nodes], getattr(b, name)[:a.n_nodes])


@pytest.mark.parametrize("env_id", IDS)
def test_lockstep_forest_equals_one_at_a_time(env_id):
    lockstep_equals_one_at_a_time(env_id)
