"""The sb3_dqn arm's pieces: its seed stream, settings, snapshot marks, weight layout and config errors."""

import numpy as np
import pytest

from rrt_ray.arms import sb3_baseline as sb
from rrt_ray.arms.context import Seeds
from rrt_ray.config import ConfigError, build_config


def test_the_sb3_stream_leaves_every_other_seed_as_it_was():
    for root in (0, 2, 12345):
        old = np.random.SeedSequence(root).spawn(6)  # what from_root spawned before the sb3 stream
        s = Seeds.from_root(root)
        assert s.learner_init == int(old[0].generate_state(1)[0])
        for seq, stream in zip(old[1:], (s.minibatch, s.guide_pool, s.tree, s.fixed_pool, s.dqn)):
            assert (seq.generate_state(4) == stream.generate_state(4)).all()
        assert not (s.sb3.generate_state(4) == s.dqn.generate_state(4)).all()


def test_each_restart_has_its_own_learner_streams_and_the_first_is_the_runs():
    s = Seeds.from_root(3)
    assert s.learner(0) == (s.learner_init, s.minibatch)
    inits = [s.learner(r)[0] for r in range(4)]
    assert len(set(inits)) == 4  # every restart starts from its own weights
    again = Seeds.from_root(3)
    for r in (1, 2):
        init, stream = s.learner(r)
        assert init == again.learner(r)[0] == s.learner(r)[0]  # asked twice, the same (nothing is spawned)
        assert (stream.generate_state(4) == again.learner(r)[1].generate_state(4)).all()
        assert not (stream.generate_state(4) == s.minibatch.generate_state(4)).all()


def test_rl_zoo_settings_per_env_and_the_default_for_other_envs():
    params, source = sb.hyperparameters("Acrobot-v1")
    assert params["learning_rate"] == 6.3e-4 and params["gradient_steps"] == -1 and "(Acrobot-v1)" in source
    params, source = sb.hyperparameters("MountainCar-v0")
    assert params["gamma"] == 0.98 and params["target_update_interval"] == 600
    cfg = build_config({"baselines": {"sb3_overrides": {"learning_starts": 100, "learning_rate": 1e-3}}})
    params, source = sb.hyperparameters(cfg.env.id, cfg.baselines.sb3_overrides)
    assert params["learning_starts"] == 100 and isinstance(params["learning_starts"], int)
    assert params["learning_rate"] == 1e-3 and params["train_freq"] == 256 and "sb3_overrides" in source


def test_a_plugin_env_gets_rl_zoos_acrobot_settings():
    params, source = sb.hyperparameters("my_pkg:Maze-v0")
    assert params == sb.RL_ZOO["Acrobot-v1"] and "no entry for my_pkg:Maze-v0" in source


def test_snapshots_as_many_as_the_dqn_arm_spread_over_the_budget():
    cfg = build_config({"learner": {"updates": 3000, "eval_every": 150}})
    marks = sb.evaluation_marks(cfg, 5000)
    assert len(marks) == 20 and marks[0] == 250 and marks[-1] == 5000
    cfg = build_config({"learner": {"updates": 100, "eval_every": 30}, "baselines": {"sb3_evaluations": 3}})
    assert sb.evaluation_marks(cfg, 500) == [166, 333, 500]


@pytest.mark.parametrize("overrides, message", [
    ({"batch_size": 64.5}, r"baselines.sb3_overrides=\{'batch_size': 64.5\}: batch_size must be a whole number"),
    ({"n_steps": 3}, r"baselines.sb3_overrides.n_steps.\[key\]='n_steps': Input should be"),
])
def test_bad_overrides_are_one_line(overrides, message):
    with pytest.raises(ConfigError, match=message):
        build_config({"baselines": {"sb3_overrides": overrides}})


def test_missing_package_is_one_config_error(monkeypatch):
    from rrt_ray.arms import run as run_mod

    real = run_mod.importlib.util.find_spec
    monkeypatch.setattr(run_mod.importlib.util, "find_spec",
                        lambda name, *a: None if name == "stable_baselines3" else real(name, *a))
    with pytest.raises(ConfigError, match=r'sb3_dqn needs Stable-Baselines3.*pip install "stable-baselines3>=2.3"'):
        run_mod.check_runnable(build_config({"run": {"arms": ["dqn", "sb3_dqn"]}}))


def test_q_net_weights_compute_sb3s_q_values():
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN

    from rrt_ray.learner.numpy_q import NumpyQ

    for env_id in ("CartPole-v1", "Acrobot-v1"):
        model = DQN("MlpPolicy", gym.make(env_id), policy_kwargs={"net_arch": [256, 256]}, seed=0, device="cpu")
        obs = np.random.default_rng(0).normal(size=(64, model.observation_space.shape[0])).astype(np.float32) * 2
        with torch.no_grad():
            want = model.q_net(torch.from_numpy(obs)).numpy()
        weights = sb.q_net_weights(model)
        assert sorted(weights) == [f"net.{i}.{p}" for i in (0, 2, 4) for p in ("bias", "weight")]
        np.testing.assert_allclose(NumpyQ(weights, "relu")(obs), want, rtol=1e-5, atol=1e-5)
