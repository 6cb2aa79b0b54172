"""TD targets, the learner's update, the buffer."""

import numpy as np
import pytest
import torch

from rrt_ray.buffer import UniformReplay
from rrt_ray.config import Config
from rrt_ray.learner import DQNLearner, NumpyQ, QNetwork
from rrt_ray.learner.dqn import td_targets
from rrt_ray.types import Transitions


def test_td_targets_terminated_and_truncated():
    # three transitions: ordinary, terminated, truncated (time limit: still bootstraps)
    reward = torch.tensor([1.0, 1.0, 1.0])
    terminated = torch.tensor([False, True, False])
    next_q = torch.tensor([[2.0, 5.0], [7.0, 3.0], [4.0, 1.0]])
    y = td_targets(reward, terminated, next_q, gamma=0.5)
    np.testing.assert_allclose(y.numpy(), [1 + 0.5 * 5, 1.0, 1 + 0.5 * 4])
    # double-Q: the online net picks the action, the target net values it
    online = torch.tensor([[9.0, 0.0], [0.0, 9.0], [0.0, 9.0]])
    y2 = td_targets(reward, terminated, next_q, gamma=0.5, next_q_online=online)
    np.testing.assert_allclose(y2.numpy(), [1 + 0.5 * 2, 1.0, 1 + 0.5 * 1])


def test_learner_fits_a_fixed_target():
    cfg = Config(learner={"lr": 1e-2, "gamma": 0.0, "target_update_every": 5, "batch_size": 4},
                 network={"hidden": [16]})
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
    batch = {"obs": np.eye(2, dtype=np.float32), "action": np.array([0, 1]), "reward": np.array([1.0, -1.0], np.float32),
             "next_obs": np.eye(2, dtype=np.float32), "terminated": np.array([False, False])}
    for _ in range(300):
        m = learner.update(batch)
    assert m["learner/td_loss"] < 1e-3
    q = NumpyQ(learner.get_weights()[1])(np.eye(2, dtype=np.float32))
    assert q[0, 0] == pytest.approx(1.0, abs=0.05) and q[1, 1] == pytest.approx(-1.0, abs=0.05)
    assert learner.updates == 300 and learner.get_weights()[0] == 300


def _params(net) -> list[torch.Tensor]:
    return [p.detach().clone() for p in net.parameters()]


def test_target_net_lags_between_copies_and_is_what_the_td_target_uses():
    """gamma > 0, so the target net enters every TD target; it must hold the online weights of the last copy
    (every T updates) in between, and the reported loss must be computed from it, not from the online net."""
    T, gamma = 5, 0.9
    cfg = Config(learner={"lr": 1e-2, "gamma": gamma, "target_update_every": T, "batch_size": 4},
                 network={"hidden": [16]})
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
    rng = np.random.default_rng(0)
    batch = {"obs": rng.normal(size=(8, 2)).astype(np.float32), "action": rng.integers(0, 2, 8),
             "reward": rng.normal(size=8).astype(np.float32), "next_obs": rng.normal(size=(8, 2)).astype(np.float32),
             "terminated": np.zeros(8, bool)}
    copied = _params(learner.q)  # the target starts as a copy of the online net
    for u in range(1, 3 * T + 3):
        with torch.no_grad():
            online = learner.q(torch.as_tensor(batch["obs"]))
            q_taken = online.gather(1, torch.as_tensor(batch["action"])[:, None]).squeeze(1)
            y_target = torch.as_tensor(batch["reward"]) + gamma * learner.target(
                torch.as_tensor(batch["next_obs"])).max(dim=1).values
            y_online = torch.as_tensor(batch["reward"]) + gamma * learner.q(
                torch.as_tensor(batch["next_obs"])).max(dim=1).values
        loss = learner.update(batch)["learner/td_loss"]
        assert loss == pytest.approx(torch.mean((q_taken - y_target) ** 2).item(), rel=1e-5)
        if u % T != 1:  # after the first update past a copy the online net has moved: the two targets differ
            assert torch.mean((q_taken - y_online) ** 2).item() != pytest.approx(loss, rel=1e-3)
        if u % T == 0:
            copied = _params(learner.q)
        for t, c in zip(learner.target.parameters(), copied):
            assert torch.equal(t, c), f"update {u}: the target must hold the online weights of the last copy"
        lagging = any(not torch.equal(t, p) for t, p in zip(learner.target.parameters(), learner.q.parameters()))
        assert lagging == (u % T != 0), f"update {u}"


def test_divergence_stops_before_the_step_or_warns_once():
    from rrt_ray.errors import DivergenceError

    batch = {"obs": np.eye(2, dtype=np.float32), "action": np.array([0, 1]), "reward": np.array([1.0, np.nan], np.float32),
             "next_obs": np.eye(2, dtype=np.float32), "terminated": np.array([False, False])}
    cfg = Config(learner={"batch_size": 2}, network={"hidden": [8]})
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
    before = _params(learner.q)
    with pytest.raises(DivergenceError, match="diverged at update 1: learner/td_loss=nan"):
        learner.update(batch)
    assert all(torch.equal(a, b) for a, b in zip(before, learner.q.parameters()))  # the weights are kept
    huge = Config(learner={"batch_size": 2, "lr": 1e6}, network={"hidden": [8]})
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=huge.network, learner_cfg=huge.learner, seed=0)
    batch["reward"] = np.array([1.0, -1.0], np.float32)
    with pytest.raises(DivergenceError, match=r"learner/q_m(ax|in)=.*above learner.divergence_limit=1e\+06"):
        for _ in range(10):
            learner.update(batch)
    warn = Config(learner={"batch_size": 2, "lr": 1e6, "on_divergence": "warn"}, network={"hidden": [8]})
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=warn.network, learner_cfg=warn.learner, seed=0)
    for _ in range(10):
        learner.update(batch)
    assert learner.diverged is not None and learner.updates == 10 and learner.diverged.update <= 10


def test_numpy_q_matches_torch():
    net = QNetwork(4, 3, [32, 32])
    x = np.random.default_rng(0).normal(size=(7, 4)).astype(np.float32)
    np.testing.assert_allclose(NumpyQ(net.get_weights())(x), net(torch.as_tensor(x)).detach().numpy(), rtol=1e-4, atol=1e-5)


def _t(n, start=0):
    a = np.arange(start, start + n)
    return Transitions(obs=a[:, None].astype(np.float32), action=a % 2, reward=a.astype(np.float32),
                       next_obs=a[:, None].astype(np.float32), terminated=np.zeros(n, bool),
                       truncated=np.zeros(n, bool), weights_version=np.zeros(n, np.int32),
                       node=a + 1, parent=a)


def test_buffer_fixed_and_circular(rng):
    fixed = UniformReplay(10, 1)
    fixed.add(_t(6))
    with pytest.raises(ValueError, match="buffer full"):
        fixed.add(_t(6))
    circ = UniformReplay(5, 1, circular=True)
    circ.add(_t(3))
    circ.add(_t(4, start=3))
    assert len(circ) == 5 and circ.added == 7
    np.testing.assert_array_equal(circ.contents().reward, [2, 3, 4, 5, 6])  # oldest first, oldest two dropped
    batch = circ.sample(1000, rng)
    assert set(batch["reward"].tolist()) == {2, 3, 4, 5, 6}


# -- options for offline data ------------------------------------------------------------------------
from rrt_ray.learner.dqn import value_targets  # noqa: E402


def test_value_targets_modes():
    td = torch.tensor([1.0, -5.0, 3.0])
    graph = torch.tensor([2.0, -7.0, 0.5])
    np.testing.assert_allclose(value_targets(td, graph, "td").numpy(), td.numpy())
    np.testing.assert_allclose(value_targets(td, graph, "graph").numpy(), graph.numpy())
    np.testing.assert_allclose(value_targets(td, graph, "td_graph_bound").numpy(), [2.0, -5.0, 3.0])
    with pytest.raises(ValueError, match="graph_target"):
        value_targets(td, None, "td_graph_bound")


def _batch():
    return {"obs": np.eye(2, dtype=np.float32), "action": np.array([0, 1]), "reward": np.array([1.0, -1.0], np.float32),
            "next_obs": np.eye(2, dtype=np.float32), "terminated": np.array([False, False])}


def _learner(**learner):
    cfg = Config(learner={"lr": 1e-2, "gamma": 0.5, "batch_size": 2, "updates": 100, **learner}, network={"hidden": [8]})
    return DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0,
                      q_bounds=(-2.0, 2.0))


def test_clipped_targets_and_q_bound_tracking():
    lr = _learner(clip_targets=True, target="graph")
    batch = {**_batch(), "graph_target": np.array([50.0, -50.0], np.float32)}  # far outside [-2, 2]
    for _ in range(200):
        lr.update(batch)
    q = NumpyQ(lr.get_weights()[1])(np.eye(2, dtype=np.float32))
    assert q[0, 0] == pytest.approx(2.0, abs=0.1) and q[1, 1] == pytest.approx(-2.0, abs=0.1)
    unclipped = _learner(target="graph")
    for _ in range(200):
        unclipped.update(batch)
    assert unclipped.q_bound_exceeded_at is not None  # Q went to +-50: flagged


def test_value_target_override_keeps_circular_buffers_on_td():
    lr = _learner(target="td_graph_bound")
    assert DQNLearner(obs_dim=2, n_actions=2, network_cfg=Config().network, learner_cfg=lr.cfg, seed=0,
                      value_target="td").value_target == "td"
    with pytest.raises(ValueError, match="graph_target"):
        lr.update(_batch())  # a fixed-pool learner without graph targets in its batch is a bug, not a silent td


def test_input_norm_scales_bounded_dims_and_exports_a_plain_mlp():
    from rrt_ray.learner.network import input_affine

    offset, scale = input_affine([-1.2, -0.07, -np.inf], [0.6, 0.07, np.inf], 3)
    np.testing.assert_allclose(offset, [-0.3, 0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(scale, [2 / 1.8, 2 / 0.14, 1.0], rtol=1e-6)  # unbounded: passes unscaled
    bounds = (np.array([-1.2, -0.07, -np.inf]), np.array([0.6, 0.07, np.inf]))
    net = QNetwork(3, 3, [16, 16], "relu", bounds)
    x = np.random.default_rng(0).uniform([-1.2, -0.07, -5], [0.6, 0.07, 5], (64, 3)).astype(np.float32)
    inside = net(torch.as_tensor(x)).detach().numpy()
    raw = net.net(torch.as_tensor((x - offset) * scale)).detach().numpy()
    np.testing.assert_allclose(inside, raw)  # forward scales the inputs first
    exported = net.get_weights()
    np.testing.assert_allclose(NumpyQ(exported)(x), inside, atol=1e-5)  # folded into the first layer
    again = QNetwork(3, 3, [16, 16], "relu", bounds)
    again.set_weights(exported)  # the inverse: the same internal parameters back
    for a, b in zip(net.parameters(), again.parameters()):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), atol=1e-5)


def test_input_norm_changes_learning_not_the_function_class():
    cfg = Config(network={"hidden": [8], "input_norm": "obs_bounds"})
    bounds = (np.array([-1.0, -0.1]), np.array([1.0, 0.1]))
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0,
                         input_bounds=bounds)
    assert learner.q.scaled and learner.target.scaled
    with pytest.raises(ValueError, match="input_norm"):
        DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
    plain = DQNLearner(obs_dim=2, n_actions=2, network_cfg=Config().network, learner_cfg=cfg.learner, seed=0,
                       input_bounds=bounds)
    assert not plain.q.scaled  # the default ignores the bounds: the paper's raw inputs


def test_rllib_arm_records_the_options_it_cannot_replicate():
    from rrt_ray.arms.rllib.baseline import not_replicated

    assert not_replicated(Config()) == []
    cfg = Config(network={"input_norm": "obs_bounds"}, learner={"clip_targets": True})
    assert not_replicated(cfg) == ["learner.clip_targets=True", "network.input_norm='obs_bounds'"]


def test_fourier_features_fold_the_input_scaling_and_numpy_matches_torch():
    import torch

    from rrt_ray.learner import NumpyQ, QNetwork

    torch.manual_seed(0)
    low, high = np.array([-1.2, -0.07]), np.array([0.6, 0.07])
    net = QNetwork(2, 3, [16], "relu", (low, high), fourier_features=8, fourier_scale=5.0)
    obs = np.random.default_rng(0).uniform(low, high, size=(32, 2)).astype(np.float32)
    with torch.no_grad():
        want = net(torch.as_tensor(obs)).numpy()
    weights = net.get_weights()
    np.testing.assert_allclose(NumpyQ(weights)(obs), want, rtol=1e-4, atol=1e-4)
    other = QNetwork(2, 3, [16], "relu", (low, high), fourier_features=8, fourier_scale=5.0)
    other.set_weights(weights)
    with torch.no_grad():
        np.testing.assert_allclose(other(torch.as_tensor(obs)).numpy(), want, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_the_margin_loss_makes_the_expert_action_lead_only_when_it_is_on(weight):
    """learner.margin_weight: beside TD on other states, the expert's (obs, action) pairs get a large margin
    (DQfD): after training, the expert action leads by about the margin there; with weight 0 nothing pulls it."""
    cfg = Config(learner={"lr": 1e-2, "gamma": 0.0, "batch_size": 2, "target": "graph", "margin_weight": weight,
                          "margin": 0.8}, network={"hidden": [16]})
    learner = DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
    expert_obs = np.array([[0.5, -0.5]], np.float32)
    batch = {"obs": np.eye(2, dtype=np.float32), "action": np.array([0, 1]), "reward": np.zeros(2, np.float32),
             "next_obs": np.eye(2, dtype=np.float32), "terminated": np.array([True, True]),
             "graph_target": np.zeros(2, np.float32), "expert_obs": expert_obs, "expert_action": np.array([1])}
    before = learner.q(torch.as_tensor(expert_obs)).detach()[0]
    for _ in range(300):
        learner.update(batch)
    q = learner.q(torch.as_tensor(expert_obs)).detach()[0]
    if weight:
        assert float(q[1] - q[0]) >= 0.8 - 1e-2
    else:
        assert float(q[1] - q[0]) < 0.8 and not torch.equal(q, before)  # trained, but no margin


@pytest.mark.parametrize("ties", [False, True])
def test_margin_ties_keeps_an_equally_good_action_level_with_the_expert_one(ties):
    """learner.margin_ties: the batch's expert_mask (actions 0 and 1 equally best) counts both as the expert's;
    off, only the expert_action (0) leads, by the margin, and 1 is pushed down with 2."""
    cfg = Config(learner={"lr": 1e-2, "gamma": 0.0, "batch_size": 2, "target": "graph", "margin_weight": 1.0,
                          "margin": 0.8, "margin_ties": ties}, network={"hidden": [16]})
    learner = DQNLearner(obs_dim=2, n_actions=3, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0)
    expert_obs = np.array([[0.5, -0.5]], np.float32)
    batch = {"obs": np.eye(2, dtype=np.float32), "action": np.array([2, 2]), "reward": np.zeros(2, np.float32),
             "next_obs": np.eye(2, dtype=np.float32), "terminated": np.array([True, True]),
             "graph_target": np.zeros(2, np.float32), "expert_obs": expert_obs, "expert_action": np.array([0]),
             "expert_mask": np.array([[True, True, False]])}
    for _ in range(300):
        learner.update(batch)
    q = learner.q(torch.as_tensor(expert_obs)).detach()[0]
    assert float(max(q[0], q[1]) - q[2]) >= 0.8 - 1e-2  # either way the non-expert action trails by the margin
    if ties:
        assert float(abs(q[0] - q[1])) < 0.8 - 1e-2  # nothing pulls the two apart
    else:
        assert float(q[0] - q[1]) >= 0.8 - 1e-2


def test_lr_final_decays_linearly_to_its_fraction_and_one_keeps_it_constant():
    decaying = _learner(lr_final=0.1)  # lr 1e-2 over 100 updates
    seen = []
    for _ in range(120):  # past learner.updates it stays at the final rate
        decaying.update(_batch())
        seen.append(decaying.optimizer.param_groups[0]["lr"])
    assert seen[0] == pytest.approx(1e-2) and seen[99] == pytest.approx(1e-3) and seen[119] == pytest.approx(1e-3)
    assert seen[50] == pytest.approx(1e-2 * (1 - 0.9 * 50 / 99))
    assert np.all(np.diff(seen[:100]) < 0)
    constant = _learner()
    for _ in range(3):
        constant.update(_batch())
    assert constant.optimizer.param_groups[0]["lr"] == pytest.approx(1e-2)
    restored = _learner(lr_final=0.1)
    restored.restore(decaying.save())
    restored.update(_batch())  # the schedule follows the restored update count, not a fresh start
    assert restored.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)


def test_lr_final_spans_the_updates_the_learner_is_given():
    cfg = Config(learner={"lr": 1e-2, "updates": 100, "batch_size": 2, "lr_final": 0.5}, network={"hidden": [8]})
    guide = DQNLearner(obs_dim=2, n_actions=2, network_cfg=cfg.network, learner_cfg=cfg.learner, seed=0,
                       total_updates=11)
    for _ in range(11):
        guide.update(_batch())
    assert guide.optimizer.param_groups[0]["lr"] == pytest.approx(0.5e-2)  # its 11, not learner.updates' 100
