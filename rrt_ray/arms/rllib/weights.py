"""Weights and transitions between RLlib's DQN and ours (used by both RLlib arms).

    rlmodule_to_qnetwork / qnetwork_to_rlmodule   DefaultDQNTorchRLModule state <-> QNetwork `net.{i}`
    dueling_to_qnetwork                           a dueling module (encoder, af and vf heads) -> `net.{i}`
    initial_weights, seed_replay                  our arms' initial weights and minibatch stream, for RLlib
    load_weights / learner_weights                into / out of the algorithm's learner (and env runners)
    module_q_values, q_mapping_error              checks that the two networks compute the same Q
    replay_contents                               an EpisodeReplayBuffer's transitions in our layout
"""

from __future__ import annotations

import numpy as np
import torch

from rrt_ray.arms.context import Seeds
from rrt_ray.config import Config
from rrt_ray.learner.network import QNetwork
from rrt_ray.learner.numpy_q import NumpyQ, Weights
from rrt_ray.types import Transitions

MODULE_ID = "default_policy"


def _linears(state: dict, prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
    idx = sorted({int(k[len(prefix):].split(".")[0]) for k in state if k.startswith(prefix)})
    return [(np.asarray(state[f"{prefix}{i}.weight"]), np.asarray(state[f"{prefix}{i}.bias"])) for i in idx]


def rlmodule_to_qnetwork(state: dict) -> Weights:
    """DefaultDQNTorchRLModule state (encoder MLP + one-layer `af` head) -> QNetwork `net.{i}` layout."""
    layers = _linears(state, "encoder.net.mlp.") + _linears(state, "af.net.mlp.")
    if len(_linears(state, "af.net.mlp.")) != 1:
        raise ValueError("RLModule head must be a single linear layer (head_fcnet_hiddens=[])")
    out = {}
    for k, (w, b) in enumerate(layers):
        out[f"net.{2 * k}.weight"] = np.array(w, np.float32)
        out[f"net.{2 * k}.bias"] = np.array(b, np.float32)
    return out


def dueling_to_qnetwork(state: dict) -> Weights:
    """A dueling DefaultDQNTorchRLModule (num_atoms 1) as one plain MLP on raw observations.

    Q = V + A - mean(A): the encoder's layers stay; the two heads' hidden layers are stacked side by side
    (they read the same encoder output), and the last layer computes A - mean(A) + V from both. The
    activations are the encoder's for its layers, then the heads' (NumpyQ takes one per hidden layer)."""
    enc, af, vf = (_linears(state, f"{p}.net.mlp.") for p in ("encoder", "af", "vf"))
    if len(af) != len(vf) or len(af) < 1:
        raise ValueError("dueling heads must have the same depth")
    layers = list(enc)
    for (wa, ba), (wv, bv) in zip(af[:-1], vf[:-1]):  # side by side: block-diagonal after the first
        if len(layers) == len(enc):
            layers.append((np.concatenate([wa, wv]), np.concatenate([ba, bv])))
        else:
            z_av, z_va = np.zeros((wa.shape[0], wv.shape[1])), np.zeros((wv.shape[0], wa.shape[1]))
            layers.append((np.block([[wa, z_av], [z_va, wv]]), np.concatenate([ba, bv])))
    (wa, ba), (wv, bv) = af[-1], vf[-1]
    wa64, ba64 = wa.astype(np.float64), ba.astype(np.float64)
    w_adv = wa64 - wa64.mean(axis=0, keepdims=True)  # A - mean(A) is linear in the advantage features
    w_val = np.repeat(wv.astype(np.float64), wa.shape[0], axis=0)
    if len(af) == 1:  # no head hidden layers: both read the encoder output
        layers.append((w_adv + w_val, ba64 - ba64.mean() + bv.astype(np.float64)))
    else:
        layers.append((np.concatenate([w_adv, w_val], axis=1), ba64 - ba64.mean() + bv.astype(np.float64)))
    return {f"net.{2 * k}.{part}": np.asarray(v, np.float32) for k, (w, b) in enumerate(layers)
            for part, v in (("weight", w), ("bias", b))}


def qnetwork_to_rlmodule(weights: Weights, *, target: bool = True) -> dict[str, np.ndarray]:
    """The inverse, for the online net and (target=True) the target net alike."""
    n = len(weights) // 2
    out = {}
    for k in range(n):
        dst = f"encoder.net.mlp.{2 * k}" if k < n - 1 else "af.net.mlp.0"
        for part in ("weight", "bias"):
            out[f"{dst}.{part}"] = weights[f"net.{2 * k}.{part}"]
            if target:
                out[f"_target_{dst}.{part}"] = weights[f"net.{2 * k}.{part}"]
    return out


def initial_weights(cfg: Config, obs_dim: int, n_actions: int) -> Weights:
    """The exact initial weights our arms start from (DQNLearner seeds torch, then builds its QNetwork)."""
    torch.manual_seed(Seeds.from_root(cfg.run.seed).learner_init)
    return QNetwork(obs_dim, n_actions, list(cfg.network.hidden), cfg.network.activation).get_weights()


def seed_replay(algo, cfg: Config) -> None:
    """EpisodeReplayBuffer draws from `np.random.default_rng(None)`; give it our minibatch stream instead."""
    algo.local_replay_buffer.rng = np.random.default_rng(Seeds.from_root(cfg.run.seed).minibatch)


def load_weights(algo, weights: Weights) -> None:
    """Put our weights into the learner's module (online and target) and push them to the env runners."""
    algo.learner_group.set_weights({MODULE_ID: qnetwork_to_rlmodule(weights)})
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)


def learner_weights(algo) -> Weights:
    return rlmodule_to_qnetwork(algo.learner_group.get_weights(module_ids=[MODULE_ID])[MODULE_ID])


def module_q_values(module, obs: np.ndarray) -> np.ndarray:
    """Q values of a DQN RLModule (online net) for a batch of observations."""
    from ray.rllib.core.columns import Columns

    with torch.no_grad():
        return module.compute_q_values({Columns.OBS: torch.from_numpy(np.asarray(obs, np.float32))})["qf_preds"].numpy()


def q_mapping_error(module, weights: Weights, cfg: Config, obs_dim: int, n: int = 256, seed: int = 0) -> float:
    """Max |Q_rlmodule(o) - Q_ours(o)| / max(1, max |Q|) over random observations, for NumpyQ and the
    torch QNetwork (relative: float32 rounding grows with the size of the Q values)."""
    obs = (np.random.default_rng(seed).normal(size=(n, obs_dim)) * 2.0).astype(np.float32)
    q_rl = module_q_values(module, obs)
    activation = cfg.network.activation
    with torch.no_grad():
        net = QNetwork(obs_dim, q_rl.shape[1], list(cfg.network.hidden), activation)
        net.set_weights(weights)
        q_torch = net(torch.from_numpy(obs)).numpy()
    q_np = NumpyQ(weights, activation)(obs)
    err = max(np.abs(q_rl - q_np).max(), np.abs(q_rl - q_torch).max())
    return float(err / max(1.0, float(np.abs(q_rl).max())))


def replay_contents(buffer) -> Transitions:
    """An EpisodeReplayBuffer's transitions in our layout (the arm's training buffer, for coverage plots)."""
    from ray.rllib.utils.metrics import WEIGHTS_SEQ_NO

    parts = []
    ids = 0
    for ep in buffer.episodes:
        n = len(ep)
        if n == 0:
            continue
        obs = np.asarray(ep.get_observations(), np.float32).reshape(n + 1, -1)
        last = np.zeros(n, bool)
        last[-1] = True
        version = (np.asarray(ep.get_extra_model_outputs(WEIGHTS_SEQ_NO), np.int32).reshape(n)
                   if WEIGHTS_SEQ_NO in ep.extra_model_outputs else np.zeros(n, np.int32))
        parts.append(Transitions(obs=obs[:-1], action=np.asarray(ep.get_actions(), np.int64).reshape(n),
                                 reward=np.asarray(ep.get_rewards(), np.float32).reshape(n), next_obs=obs[1:],
                                 terminated=last & ep.is_terminated, truncated=last & ep.is_truncated,
                                 weights_version=version, node=np.arange(ids + 1, ids + n + 1),
                                 parent=np.arange(ids, ids + n)))
        ids += n + 1
    return Transitions.concatenate(parts) if parts else Transitions.empty(0)
