"""The Q-network's function in numpy, from its weights: the tree's hot path, the evaluator and a saved policy.

A torch forward at batch 1 costs ~3x a numpy one, and a process that only acts (an explorer actor, `rrt-ray eval`)
then never imports torch (~2 s of CPU per process).
"""

from __future__ import annotations

import numpy as np

from rrt_ray.learner.egocentric import SPEC_KEY, egocentric

Weights = dict[str, np.ndarray]


class NumpyQ:
    """Callable obs -> Q values, from a `QNetwork` state dict (weights as numpy arrays).

    `activation` is one name for every hidden layer, or one per hidden layer (a peer's network folded into
    this layout, e.g. RLlib's tanh encoder under relu dueling heads)."""

    def __init__(self, weights: Weights, activation: str | tuple[str, ...] = "relu"):
        linear = sorted({k.rsplit(".", 1)[0] for k in weights if k.startswith("net.")}, key=lambda k: int(k.split(".")[1]))
        self.features = None
        self.ego_spec = np.asarray(weights[SPEC_KEY], np.int64) if SPEC_KEY in weights else None
        if "features.weight" in weights:
            self.features = (np.ascontiguousarray(weights["features.weight"].T, np.float32),
                             np.asarray(weights["features.bias"], np.float32))
        # store transposed, contiguous float32: obs @ W.T is the hot operation
        self.layers = [
            (np.ascontiguousarray(weights[f"{name}.weight"].T, np.float32), np.asarray(weights[f"{name}.bias"], np.float32))
            for name in linear
        ]
        self.activation = activation
        hidden = len(self.layers) - 1
        self.activations = (activation,) * hidden if isinstance(activation, str) else tuple(activation)
        if len(self.activations) != hidden:
            raise ValueError(f"activation={activation!r}: one per hidden layer ({hidden})")
        self.n_actions = self.layers[-1][1].shape[0]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        if self.ego_spec is not None:
            x = egocentric(x, self.ego_spec)
        if self.features is not None:
            h = x @ self.features[0] + self.features[1]
            x = np.concatenate([np.sin(h), np.cos(h)], axis=1)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            x = x @ w
            x += b
            if i < last:
                if self.activations[i] == "relu":
                    np.maximum(x, 0.0, out=x)
                else:
                    np.tanh(x, out=x)
        return x
