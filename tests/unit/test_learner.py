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


def test_learner_fits_a_fixed_target_and_copies_target_net():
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
    for a, b in zip(learner.q.parameters(), learner.target.parameters()):
        assert torch.equal(a, b)  # 300 is a multiple of 5: just copied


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
