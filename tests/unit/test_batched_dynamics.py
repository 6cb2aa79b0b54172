"""The built-in envs' batched numpy step equals Gymnasium's own float64 step, state by state, to the bit (the
evaluator steps its episodes with it, so a score is the one Gymnasium's own step gives)."""

import numpy as np
import pytest

from rrt_ray.config import Config
from rrt_ray.envs import make_env

N = 12_000  # >= 10,000 random states and actions per env


def random_states(env, rng, n):
    """Inside the tree's bounds, and a quarter in a box 1.5x wider: clips, wraps and both ends of the track."""
    low, high = env.state_low, env.state_high
    mid, half = (low + high) / 2, (high - low) / 2
    inside = rng.uniform(low, high, size=(n - n // 4, env.state_dim))
    wide = rng.uniform(mid - 1.5 * half, mid + 1.5 * half, size=(n // 4, env.state_dim))
    return np.concatenate((inside, wide))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_step_many_equals_gymnasium_step(env_id):
    env = make_env(Config(env={"id": env_id}).env)
    assert env.batched
    rng = np.random.default_rng(10)
    states = random_states(env, rng, N)
    if env_id == "MountainCar-v0":  # the inelastic left wall and the goal edge, exactly
        states[:200, 0] = env.env.min_position
        states[200:400, 0] = env.env.goal_position - rng.uniform(0, 0.01, 200)
    actions = rng.integers(env.n_actions, size=N)
    elapsed = rng.integers(0, env.max_episode_steps, size=N)
    elapsed[:500] = env.max_episode_steps - 1  # the time limit on the next step
    batch = env.step_many(states, elapsed, actions)
    ref = [env.step_from(s, int(e), int(a)) for s, e, a in zip(states, elapsed, actions)]
    np.testing.assert_array_equal(batch.state, np.stack([r.state for r in ref]))
    np.testing.assert_array_equal(batch.reward, [r.reward for r in ref])
    np.testing.assert_array_equal(batch.terminated, [r.terminated for r in ref])
    np.testing.assert_array_equal(batch.truncated, [r.truncated for r in ref])
    np.testing.assert_array_equal(batch.obs, np.stack([r.obs for r in ref]))
    assert batch.obs.dtype == np.float32 and batch.state.dtype == np.float64
    assert batch.terminated.any() and (~batch.terminated).any() and batch.truncated.any()


def test_shaping_and_plugins_fall_back():
    shaped = make_env(Config(env={"id": "MountainCar-v0", "reward_shaping": "public_code"}).env)
    assert not shaped.batched


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
@pytest.mark.parametrize("expand", ["one", "all"])
def test_lockstep_with_batched_dynamics_grows_the_fallback_forest(env_id, expand):
    """rollout_batch > 1 through step_many: the same forest as stepping each rollout with step_from."""
    from rrt_ray.explorer import Explorer
    from tests.conftest import random_weights

    cfg = Config(env={"id": env_id}, tree={"n_samples": 1200, "rollout_batch": 8, "expand": expand})
    env = make_env(cfg.env)
    w = random_weights(env.obs_dim, env.n_actions)
    fast = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=5, weights=w)
    slow = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=5, weights=w)
    assert fast._batched
    slow._batched = False  # the one-at-a-time path a plug-in env without step_many takes
    for ex in (fast, slow):
        ex.grow(700)
        ex.grow(500)
    a, b = fast.forest, slow.forest
    n = a.n_nodes
    assert n == b.n_nodes
    for name in ("parent", "action", "terminated", "truncated", "elapsed", "tried"):
        np.testing.assert_array_equal(getattr(a, name)[:n], getattr(b, name)[:n])
    np.testing.assert_allclose(a.state[:n], b.state[:n], rtol=0, atol=1e-12)


def test_plugin_env_without_batched_step_falls_back(monkeypatch):
    from pathlib import Path

    from rrt_ray.explorer import Explorer

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2] / "examples"))
    cfg = Config(env={"id": "rooms_env:Rooms-v0"}, guide={"pool_size": 0},
                 tree={"n_samples": 300, "rollout_batch": 8, "metric": "euclidean_state"})
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=0, weights=None)
    assert not ex.env.batched and not ex._batched
    assert len(ex.grow(300).action) == 300
