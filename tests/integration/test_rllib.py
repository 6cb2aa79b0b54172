"""RLlib arms: the built DQN config matches ours, the weight mapping is exact, tiny runs complete.

Every RLlib run here is inline (0 env runners, local learner) on the tier's 2-CPU local Ray
(`ray_local`, tests/integration/conftest.py).
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from rrt_ray.arms.rllib import baseline as rb
from rrt_ray.arms.rllib import weights as rw
from rrt_ray.arms.context import ArmResult
from rrt_ray.config import build_config
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.learner import NumpyQ, QNetwork

pytestmark = pytest.mark.ray

ROW_KEYS = {"arm", "phase", "updates", "env_steps", "wall_s", "eval/return_mean", "eval/return_std",
            "eval/return_min", "eval/return_max", "eval/episodes", "eval/paper_style_return",
            "eval/val_return_mean", "eval/val_return_std"}
TINY = {"network": {"hidden": [32, 32]}, "tree": {"n_samples": 200},
        "learner": {"updates": 200, "batch_size": 32, "eval_every": 100}, "eval": {"episodes": 3}}


def _key(t):
    """Transitions as a sorted multiset of (obs, action, next_obs, terminated)."""
    return sorted(zip(map(bytes, t.obs), t.action.tolist(), map(bytes, t.next_obs), t.terminated.tolist()))


# -- config: no training ---------------------------------------------------------------------------
def test_built_config_matches_ours_field_by_field():
    cfg = build_config({
        "run": {"seed": 7}, "env": {"max_episode_steps": 200},
        "network": {"hidden": [64, 32], "activation": "tanh"},
        "learner": {"lr": 3e-4, "gamma": 0.99, "batch_size": 64, "updates": 500, "target_update_every": 20,
                    "loss": "huber", "double_q": True, "grad_clip": 10.0, "eval_every": 50},
        "baselines": {"dqn_env_steps": 1000, "dqn_learning_starts": 100, "dqn_buffer_capacity": 700,
                      "epsilon_start": 0.9, "epsilon_end": 0.1, "epsilon_fraction": 0.3},
    })
    rl = rb.to_rllib(cfg)
    rl.validate()
    mapping = rb.field_mapping(cfg, rl)
    assert {k: v for k, v in mapping.items() if v[0] != v[1]} == {}
    # the conversions, by hand: 500 updates over 900 env steps = 5 updates per 9 sampled steps
    plan = rb.dqn_plan(cfg)
    assert (plan.fragment, plan.updates_per_step) == (9, 5)
    assert rl.get_rollout_fragment_length() == 9
    assert rl.training_intensity == pytest.approx(5 * 64 / 9)
    assert rl.target_network_update_freq == 36  # 20 updates x 900/500 env steps per update
    assert rl.num_steps_sampled_before_learning_starts == 101  # RLlib: sampled >= 101; ours: after 100
    assert rl.epsilon == [(0, 0.9), (300.0, 0.1)]
    assert rl.min_sample_timesteps_per_iteration == 9  # one training_step per algo.train()
    assert (rl.dueling, rl.double_q, rl.n_step, rl.num_env_runners) == (False, True, 1, 0)
    assert rl.env == "CartPole-v1" and rl.env_config == {"max_episode_steps": 200}


def test_plan_approximates_ratios_it_cannot_hit():
    plan = rb.Plan.make(total_env_steps=1000, learning_starts=3, updates=1000, target_update_every=10)
    assert Fraction(plan.updates_per_step, plan.fragment) == Fraction(1000, 997).limit_denominator(rb.MAX_FRAGMENT)
    assert plan.fragment <= rb.MAX_FRAGMENT


def test_rrt_config_swaps_the_sampler_and_keeps_the_whole_forest():
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    from rrt_ray.arms.rllib import rrt as rr

    cfg = build_config(TINY)
    rl = rr.to_rllib_rrt(cfg, rllib_eval_episodes=2)
    assert issubclass(rl.env_runner_cls, rr.RRTEnvRunner) and rl.env_runner_cls.rrt_config == cfg
    assert rl.replay_buffer_config == {"type": "EpisodeReplayBuffer", "capacity": 200}
    assert rl.evaluation_config["env_runner_cls"] is SingleAgentEnvRunner
    mapping = rb.field_mapping(cfg, rl, rr.rrt_plan(cfg), buffer_capacity=200, epsilon=0.0)
    assert {k: v for k, v in mapping.items() if v[0] != v[1]} == {}


# -- weights ---------------------------------------------------------------------------------------
def test_weight_mapping_reproduces_rlmodule_q_values(ray_local):
    cfg = build_config({**TINY, "network": {"hidden": [32, 16]}})
    algo = rb.to_rllib(cfg).build_algo()
    try:
        obs = np.random.default_rng(1).normal(size=(512, 4)).astype(np.float32) * 2
        # RLlib's own initial weights -> ours
        ours = rw.learner_weights(algo)
        assert sorted(ours) == ["net.0.bias", "net.0.weight", "net.2.bias", "net.2.weight", "net.4.bias", "net.4.weight"]
        np.testing.assert_allclose(NumpyQ(ours)(obs), rw.module_q_values(algo.get_module(), obs), atol=1e-5)
        # ours -> RLlib (online and target), and back
        net = QNetwork(4, 2, [32, 16])
        rw.load_weights(algo, net.get_weights())
        back = rw.learner_weights(algo)
        assert all(np.array_equal(back[k], v) for k, v in net.get_weights().items())
        import torch

        with torch.no_grad():
            np.testing.assert_allclose(net(torch.from_numpy(obs)).numpy(), rw.module_q_values(algo.get_module(), obs),
                                       atol=1e-5)
        # after training: the learner's weights, mapped, reproduce the (synced) env runner's module
        algo.train()
        assert rw.q_mapping_error(algo.get_module(), rw.learner_weights(algo), cfg, 4) < 1e-5
        assert not np.allclose(rw.learner_weights(algo)["net.0.weight"], back["net.0.weight"])
        # and our evaluator accepts them
        scores = Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval)(rw.learner_weights(algo))
        assert scores["eval/episodes"] == 3
    finally:
        algo.stop()


def test_rllib_dqn_is_repeatable(ray_local):
    cfg = build_config(TINY)
    weights = []
    for _ in range(2):
        algo = rb.to_rllib(cfg).build_algo()
        try:
            rw.load_weights(algo, rw.initial_weights(cfg, 4, 2))
            rw.seed_replay(algo, cfg)
            for _ in range(40):
                algo.train()
            weights.append(rw.learner_weights(algo))
        finally:
            algo.stop()
    assert all(np.array_equal(weights[0][k], weights[1][k]) for k in weights[0])


# -- tiny runs -------------------------------------------------------------------------------------
def test_tiny_run_rllib_dqn_reports_our_rows(ray_local):
    cfg = build_config(TINY)
    seen = []
    res = rb.run_rllib_dqn(cfg, on_eval=seen.append)
    assert isinstance(res, ArmResult) and res.rows == seen
    assert [r["updates"] for r in res.rows] == [0, 100, 200]
    steps = [r["env_steps"] for r in res.rows]
    assert steps == sorted(steps) and steps[0] == 0 and steps[-1] == 200
    assert res.env_steps_by_phase == {"rllib_sampled": 200} and res.updates == 200
    for row in res.rows:
        assert ROW_KEYS <= set(row) and row["arm"] == "rllib_dqn" and row["eval/episodes"] == 3
    for row in res.rows[1:]:
        assert np.isfinite(row["learner/td_loss"])
        assert "rllib/train_episode_return_mean" in row
    assert res.extra["rllib"]["config_mismatches"] == {}  # algo.config read back after build_algo
    assert res.extra["rllib"]["q_mapping_rel_err"] < 1e-5
    assert len(res.extra["buffer"]) == 200


def test_rllib_dqn_divergence_stops_or_warns_like_our_learner(ray_local):
    """RLlib's mean Q above learner.divergence_limit (set absurdly low: every Q is beyond it) is a divergence:
    on_divergence stop ends the arm at the first training_step that learned, warn reports it once and goes on."""
    from rrt_ray.errors import DivergenceError

    tiny = dict(TINY, learner=dict(TINY["learner"], divergence_limit=1e-9))
    with pytest.raises(DivergenceError) as caught:
        rb.run_rllib_dqn(build_config(tiny))
    err = caught.value
    assert err.arm == "rllib_dqn" and err.quantity == "learner/q_mean" and 0 < err.update < 200
    warned = []
    res = rb.run_rllib_dqn(build_config(dict(tiny, learner=dict(tiny["learner"], on_divergence="warn"))),
                           on_divergence=warned.append)
    assert res.updates == 200 and len(warned) == 1 and warned[0].quantity == "learner/q_mean"


def test_tiny_run_rllib_rrt_feeds_the_forest_to_the_replay_buffer(ray_local):
    from rrt_ray.arms.rllib import rrt as rr

    cfg = build_config(TINY)
    algo = rr.build_rllib_rrt(cfg)
    try:
        while algo.metrics.peek(("env_runners", "num_env_steps_sampled_lifetime"), default=0) < 120:
            algo.train()  # one training_step each: 1 transition, 1 update
        runner, buffer = algo.env_runner, algo.local_replay_buffer
        forest = runner.explorer.forest.transitions()
        replay = rw.replay_contents(buffer)
        assert len(forest) == len(replay) == buffer.get_num_timesteps() == 120
        assert _key(forest) == _key(replay)  # exactly the tree's transitions, nothing else
        lengths = [len(e) for e in buffer.episodes]
        K = cfg.tree.rollout_k
        assert max(lengths) <= K  # one episode id per rollout chain (chunks of one chain joined by id)
        assert buffer.get_num_episodes() == runner.chains_done + len(runner.open_chains)
        cut = [e for e in buffer.episodes if e.is_truncated]
        assert cut and all(len(e) == K for e in cut)  # K-step cuts bootstrap; CartPole never hits its limit here
        assert sum(e.is_terminated for e in buffer.episodes) == int(forest.terminated.sum())
    finally:
        algo.stop()

    res = rr.run_rllib_rrt(cfg, rllib_eval_episodes=1)
    assert [r["updates"] for r in res.rows] == [0, 100, 200]
    assert all("rllib/episode_return_mean" in r for r in res.rows)  # RLlib's eval, on the stock runner
    assert all(r["arm"] == "rllib_rrt" and ROW_KEYS <= set(r) for r in res.rows)
    assert res.env_steps_by_phase == {"rllib_sampled": 200}
    assert res.extra["tree"]["tree/transitions"] == res.extra["tree"]["buffer/timesteps"] == 200
    assert res.extra["rllib"]["q_mapping_rel_err"] < 1e-5


def test_shaped_env_gives_rllib_our_training_reward():
    import gymnasium as gym

    from rrt_ray.envs import make_env

    cfg = build_config({"env": {"id": "MountainCar-v0", "reward_shaping": "public_code", "max_episode_steps": 50}})
    name, env_config = rb._env(cfg)
    assert name != "MountainCar-v0" and env_config == {}
    theirs = rb.PublicCodeShaping(gym.make("MountainCar-v0", max_episode_steps=50), cfg.env.model_dump())
    ours = make_env(cfg.env)
    obs, _ = theirs.reset(seed=3)
    state, our_obs = ours.reset(3)
    np.testing.assert_array_equal(obs, our_obs)
    rng = np.random.default_rng(0)
    for t in range(50):
        a = int(rng.integers(3))
        obs, reward, term, trunc, _ = theirs.step(a)
        res = ours.step_from(state, t, a)
        state = res.state
        np.testing.assert_allclose(obs, res.obs)
        assert reward == pytest.approx(res.reward) and (term, trunc) == (res.terminated, res.truncated)


# -- rllib_settings: tuned_example (the default) ---------------------------------------------------
def test_the_tuned_examples_dueling_network_folds_into_one_plain_mlp(ray_local):
    """Q = V + A - mean(A) of RLlib's dueling module, with random (non-zero) biases, equals NumpyQ on the
    folded weights with the per-layer activations (tanh encoder, relu heads)."""
    import torch

    from rrt_ray.arms.rllib import tuned as rt

    for env_id, obs_dim, n_actions in (("CartPole-v1", 4, 2), ("Acrobot-v1", 6, 3)):
        algo = rt.tuned_config(build_config({"env": {"id": env_id}}), per_iteration=5).build_algo()
        try:
            module = algo.get_module(rw.MODULE_ID)
            with torch.no_grad():
                for name, p in module.named_parameters():
                    if name.endswith("bias"):
                        p.copy_(torch.randn_like(p))
            state = {k: v.detach().numpy() for k, v in module.state_dict().items()}
            weights = rw.dueling_to_qnetwork(state)
            assert [weights[f"net.{i}.weight"].shape for i in (0, 2, 4)] == [(256, obs_dim), (512, 256),
                                                                             (n_actions, 512)]
            assert rt.mapping_error(module, weights, obs_dim) < 1e-5
            assert rt.mapping_error(module, weights, obs_dim, activation="relu") > 1e-3  # the tanh layer matters
        finally:
            algo.stop()


def test_rllib_dqn_defaults_to_the_tuned_example_at_our_budget(ray_local, tmp_path):
    from rrt_ray.arms.run import run

    # 1,100 env steps: RLlib learns after 1,000, one update of 32 per 5-step fragment (n_step's upper end)
    cfg = build_config({"run": {"arms": ["rllib_dqn"], "progress": False}, "tree": {"n_samples": 1100},
                        "learner": {"updates": 20, "eval_every": 10}, "eval": {"episodes": 3, "validation_episodes": 2}})
    assert cfg.baselines.rllib_settings == "tuned_example"
    _, summary = run(cfg, tmp_path / "tuned")
    arm = summary["arms"]["rllib_dqn"]
    assert arm["env_steps_by_phase"] == {"rllib_sampled": 1100} and arm["updates"] == 21
    rl = arm["rllib"]
    assert rl["settings"] == "tuned_example" and "cartpole_dqn.py" in rl["source"]
    assert rl["tuned_example"]["dueling"] is True and rl["rllib_defaults"]["rollout_fragment_length"] == 5
    assert rl["plan"]["env_steps_per_row"] == 550 and rl["q_mapping_rel_err"] < 1e-5 and rl["not_replicated"] == []
    assert arm["selected_val_mean"] is not None


def test_the_tuned_example_names_its_source_per_env():
    from rrt_ray.arms.rllib import tuned as rt

    assert "no DQN tuned example" not in rt.tuned_example_for("CartPole-v1")[1]
    for env_id in ("Acrobot-v1", "MountainCar-v0"):
        settings, source = rt.tuned_example_for(env_id)
        assert settings is rt.TUNED_EXAMPLE and f"no DQN tuned example for {env_id}" in source
    assert rt.iteration_steps(5000, 5, 20) == 250 and rt.iteration_steps(50000, 5, 30) == 1250
    assert rt.iteration_steps(1100, 5, 2) == 550 and rt.iteration_steps(7, 5, 2) == 5


def test_rllib_dqn_in_the_harness_saves_a_policy_that_scores_the_same(ray_local, tmp_path):
    """Its weights reach our evaluator in our layout, so its selected snapshot is a policy file like ours."""
    from rrt_ray.arms.run import run
    from rrt_ray.evaluation import policy as pol

    # rllib_settings ours: our network layout (the tuned example's dueling fold is scored but not saved)
    run_dir, summary = run(build_config({**TINY, "run": {"arms": ["rllib_dqn"], "progress": False},
                                         "baselines": {"rllib_settings": "ours"}}), tmp_path / "run")
    entry = summary["arms"]["rllib_dqn"]
    assert entry["policy_path"] == "policies/rllib_dqn.npz" and entry["policy_selection"] == "validation"
    p = pol.load_policy(run_dir)
    assert p.arm == "rllib_dqn" and p.header["selected"]["updates"] == entry["selected_updates"]
    assert pol.score_policy(pol.run_config(run_dir), p)["eval/return_mean"] == entry["selected_eval_mean"]
