"""The policy file: a round trip without pickle, refused when damaged, one loader per `kind`; the
Context keeps the weights of the very row select_snapshot picks."""

import json

import numpy as np
import pytest
import torch

from rrt_ray.arms.context import Context
from rrt_ray.config import build_config
from rrt_ray.evaluation import policy as pol
from rrt_ray.evaluation.results import select_snapshot
from rrt_ray.learner import NumpyQ, QNetwork


def scaled_weights():
    torch.manual_seed(0)
    low, high = np.array([-2.4, -5.0, -0.2, -5.0]), np.array([2.4, 5.0, 0.2, 5.0])
    net = QNetwork(4, 2, [8], "tanh", input_bounds=(low, high))
    return net, net.get_weights()


def test_mlp_q_round_trip_acts_as_the_network_on_raw_observations(tmp_path):
    net, weights = scaled_weights()
    cfg = build_config({}, {"network.hidden": [8], "network.activation": "tanh", "network.input_norm": "obs_bounds"})
    row = {"arm": "dqn", "phase": "train", "updates": 40, "env_steps": 400, "eval/return_mean": 21.5,
           "eval/return_std": 2.0, "eval/val_return_mean": 23.0}
    path = pol.mlp_q_file(tmp_path / "p" / "dqn.npz", weights=weights, cfg=cfg, obs_dim=4, n_actions=2, arm="dqn",
                          row=row, selection="validation", input_affine=(net.input_offset.numpy(), net.input_scale.numpy()))
    p = pol.read_policy(path)
    h = p.header
    assert (h["kind"], h["env_id"], h["arm"], h["obs_dim"], h["n_actions"]) == ("mlp_q", "CartPole-v1", "dqn", 4, 2)
    assert h["spec"]["hidden"] == [8] and h["spec"]["activation"] == "tanh" and h["spec"]["input_norm"] == "obs_bounds"
    assert h["selected"] == {"phase": "train", "updates": 40, "env_steps": 400, "val_mean": 23.0, "test_mean": 21.5,
                             "test_std": 2.0}
    for k, v in weights.items():
        np.testing.assert_array_equal(p.arrays[k], v)  # bit for bit: the evaluator's own numbers
    obs = np.random.default_rng(1).normal(size=(16, 4)).astype(np.float32)
    with torch.no_grad():
        q_torch = net(torch.from_numpy(obs)).numpy()  # the network with its scaling, on raw observations
    np.testing.assert_allclose(p.q_values(obs), q_torch, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(p.q_values(obs), NumpyQ(weights, "tanh")(obs))
    actions = p(obs)
    assert actions.dtype == np.int64 and actions.shape == (16,)
    assert isinstance(p(obs[3]), int) and p(obs[3]) == actions[3]
    with np.load(path, allow_pickle=False) as z:  # opens with pickle off: nothing in it needs pickle
        assert json.loads(z["__policy__"].tobytes())["format"] == pol.FORMAT


def test_a_damaged_or_unknown_file_is_one_line(tmp_path):
    _, weights = scaled_weights()
    path = pol.save_policy(tmp_path / "x.npz", kind="mlp_q", arrays=weights,
                           header={"env_id": "CartPole-v1", "spec": {"activation": "tanh"}})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(pol.PolicyError, match="not a readable policy file"):
        pol.read_policy(path)
    path.write_bytes(data)
    with np.load(path) as z:
        entries = {k: z[k].copy() for k in z.files}
    entries["array/net.0.bias"][0] += 1.0
    np.savez(path, **entries)
    with pytest.raises(pol.PolicyError, match="sha256"):
        pol.read_policy(path)
    with pytest.raises(pol.PolicyError, match="no such file"):
        pol.read_policy(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match="not registered"):
        pol.save_policy(tmp_path / "y.npz", kind="nope", arrays={}, header={})


def test_another_kind_plugs_in_with_its_own_arrays(tmp_path):
    """A table of Q values at fixed points, acting by the nearest one: the shape of the forest policy."""

    def nearest_table(header, arrays):
        points, values = arrays["points"], arrays["values"]
        return lambda obs: values[np.argmin(((obs[:, None, :] - points[None]) ** 2).sum(-1), axis=1)]

    pol.register_kind("nearest_table", nearest_table)
    try:
        arrays = {"points": np.array([[0.0, 0.0], [1.0, 1.0]]), "values": np.array([[1.0, 0.0], [0.0, 1.0]])}
        path = pol.save_policy(tmp_path / "t.npz", kind="nearest_table", arrays=arrays, header={"env_id": "X"})
        p = pol.read_policy(path)
        assert p.header["kind"] == "nearest_table" and p(np.array([[0.1, 0.0], [0.9, 1.2]])).tolist() == [0, 1]
    finally:
        del pol.KINDS["nearest_table"]
    with pytest.raises(pol.PolicyError, match="kind='nearest_table' is not known here"):
        pol.read_policy(path)


def _context(validation: int) -> Context:
    cfg = build_config({}, {"network.hidden": [8], "eval.episodes": 1, "eval.validation_episodes": validation})
    return Context(cfg, None, progress=False)


def test_context_keeps_the_weights_of_the_row_select_snapshot_picks():
    ctx = _context(validation=2)
    vals = [5.0, 9.0, 7.0, 9.0, 3.0]  # best 9.0 at the 2nd and 4th rows: the earliest
    rows = [{"arm": "dqn", "phase": "train", "updates": 10 * i, "eval/return_mean": 1.0, "eval/val_return_mean": v}
            for i, v in enumerate(vals)]
    for i, r in enumerate(rows):
        ctx.keep(r, {"w": np.full(1, i)})
    ctx.keep({"arm": "rrt", "phase": "guide", "updates": 0, "eval/val_return_mean": 99.0}, {"w": np.full(1, -1)})
    kept = ctx.take_kept("dqn", "train")
    assert kept["row"] is select_snapshot(rows) is rows[1] and kept["weights"]["w"][0] == 1
    assert ctx.take_kept("dqn", "train") is None and "rrt:guide" in ctx.kept


def test_a_checkpoint_from_before_the_tie_rule_still_loads_its_kept_row():
    ctx = _context(validation=2)
    old = {"row": {"arm": "rrt", "phase": "train", "updates": 10, "eval/val_return_mean": 7.0},
           "weights": {"w": np.full(1, 3)}, "forest": None}
    ctx.load_kept({"rrt:train": old})
    ctx.keep({"arm": "rrt", "phase": "train", "updates": 20, "eval/val_return_mean": 6.0}, {"w": np.full(1, 4)})
    kept = ctx.take_kept("rrt", "train")
    assert kept["row"] is old["row"] and kept["weights"]["w"][0] == 3


def test_without_validation_seeds_the_final_snapshot_is_kept():
    ctx = _context(validation=0)
    for i in range(3):
        ctx.keep({"arm": "dqn", "phase": "train", "updates": i, "eval/return_mean": 10.0 - i}, {"w": np.full(1, i)})
    assert ctx.take_kept("dqn", "train")["weights"]["w"][0] == 2
