"""Restorable envs step exactly like Gymnasium's own."""

import gymnasium as gym
import numpy as np
import pytest

from rrt_ray.config import Config, ConfigError, build_config
from rrt_ray.envs import get_spec, make_env


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Acrobot-v1", "MountainCar-v0"])
def test_restored_state_steps_like_gymnasium(env_id):
    ours = make_env(Config(env={"id": env_id}).env)
    rng = np.random.default_rng(1)
    for episode in range(3):
        ref = gym.make(env_id)
        obs, _ = ref.reset(seed=episode)
        state, our_obs = ours.reset(episode)
        np.testing.assert_array_equal(obs, our_obs)
        elapsed = 0
        while True:
            a = int(rng.integers(ref.action_space.n))
            obs, r, term, trunc, _ = ref.step(a)
            res = ours.step_from(state.copy(), elapsed, a)
            np.testing.assert_array_equal(obs, res.obs)
            assert res.state.dtype == np.float64
            np.testing.assert_array_equal(np.asarray(ref.unwrapped.state, np.float64), res.state)
            assert (r, term, trunc) == (res.reward, res.terminated, res.truncated)
            np.testing.assert_array_equal(ours.observe(res.state), obs)
            state, elapsed = res.state, elapsed + 1
            if term or trunc:
                break


def test_time_limit_truncates_from_restored_step_count():
    env = make_env(Config(env={"id": "MountainCar-v0"}).env)
    s, _ = env.reset(0)
    assert env.step_from(s, 198, 1).truncated is False
    assert env.step_from(s, 199, 1).truncated is True
    capped = make_env(Config(env={"id": "MountainCar-v0", "max_episode_steps": 10}).env)
    assert capped.step_from(s, 9, 1).truncated is True


def test_public_code_shaping_is_opt_in():
    plain = make_env(Config(env={"id": "MountainCar-v0"}).env)
    shaped = make_env(Config(env={"id": "MountainCar-v0", "reward_shaping": "public_code"}).env)
    s, _ = plain.reset(0)
    assert plain.step_from(s, 0, 2).reward == -1.0
    assert shaped.step_from(s, 0, 2).reward > -1.0


def test_unknown_and_unrestorable_envs_are_clear_errors():
    with pytest.raises(ConfigError, match=r"env.id='NoSuchEnv-v9': unknown env \(restorable: Acrobot-v1"):
        get_spec("NoSuchEnv-v9")
    with pytest.raises(ConfigError, match="cannot restore state: .* lacks get_state, set_state"):
        build_config({"env": {"id": "Pendulum-v1"}})
