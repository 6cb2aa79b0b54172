"""How nodes and random targets are embedded for the nearest-node search (pure numpy).

The search maximises  score(i) = scale * <f_i, q> - bias_i  over valid nodes, which covers
  cosine_softmax_q : f = softmax(Q) / |.|,      scale 1, bias 0            (the paper)
  euclidean_state  : f = (s - low)/(high-low), scale 2, bias |f|^2        (classic RRT)
Invalid nodes get f = 0 and a huge bias, so they can never win.
"""

from __future__ import annotations

import numpy as np

METRICS = ("cosine_softmax_q", "euclidean_state")
INVALID_BIAS = np.float32(1e30)


def softmax(q: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """softmax(Q / tau) along the last axis, float32 (applied once: the public code applied it twice)."""
    z = np.asarray(q, np.float32) * np.float32(1.0 / temperature)
    z -= z.max(axis=-1, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=-1, keepdims=True)
    return z


def cosine(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))


def feature_dim(metric: str, n_actions: int, state_dim: int) -> int:
    return state_dim if metric == "euclidean_state" else n_actions


def features(metric: str, q: np.ndarray | None, states: np.ndarray | None, low=None, high=None) -> np.ndarray:
    """Node (or target) features for `metric`, one row per input row.

    The cosine feature is softmax(Q) itself (the paper), whatever the rollout temperature: a high tau
    flattens the rollout's action choice without flattening the geometry nodes are compared in.
    """
    if metric == "cosine_softmax_q":
        p = softmax(q)
        return p / np.sqrt((p * p).sum(axis=-1, keepdims=True))
    if metric == "euclidean_state":
        return ((np.asarray(states) - low) / (high - low)).astype(np.float32)
    raise ValueError(f"tree.metric={metric!r}: allowed {', '.join(METRICS)}")


def score_params(metric: str) -> tuple[float, bool]:
    """(scale, uses_sq_norm_bias) for the unified score."""
    return (1.0, False) if metric == "cosine_softmax_q" else (2.0, True)


def brute_force_nearest(metric: str, node_feats: np.ndarray, valid: np.ndarray, target: np.ndarray) -> int:
    """Reference implementation for tests: the valid node most similar / closest to the target."""
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return -1
    f = node_feats[idx].astype(np.float64)
    t = np.asarray(target, np.float64)
    if metric == "cosine_softmax_q":
        return int(idx[np.argmax(cosine(f, t[None, :]))])
    return int(idx[np.argmin(((f - t) ** 2).sum(-1))])
