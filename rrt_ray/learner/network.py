"""The Q-network (paper: MLP [256, 256] relu) in torch for learning and in numpy for the tree's hot path.

A torch forward at batch 1 costs ~3x a numpy one, so explorers evaluate the same weights in numpy.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

Weights = dict[str, np.ndarray]


class QNetwork(nn.Module):
    def __init__(self, obs_dim: int, n_actions: int, hidden: list[int], activation: str = "relu"):
        super().__init__()
        act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), act()]
            width = h
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)
        self.activation = activation

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def get_weights(self) -> Weights:
        return {k: v.detach().cpu().numpy().copy() for k, v in self.state_dict().items()}

    def set_weights(self, weights: Weights) -> None:
        self.load_state_dict({k: torch.as_tensor(np.array(v)) for k, v in weights.items()})


class NumpyQ:
    """Callable obs -> Q values, from a `QNetwork` state dict (weights as numpy arrays)."""

    def __init__(self, weights: Weights, activation: str = "relu"):
        linear = sorted({k.rsplit(".", 1)[0] for k in weights}, key=lambda k: int(k.split(".")[1]))
        # store transposed, contiguous float32: obs @ W.T is the hot operation
        self.layers = [
            (np.ascontiguousarray(weights[f"{name}.weight"].T, np.float32), np.asarray(weights[f"{name}.bias"], np.float32))
            for name in linear
        ]
        self.activation = activation
        self.n_actions = self.layers[-1][1].shape[0]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, np.float32)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            x = x @ w
            x += b
            if i < last:
                if self.activation == "relu":
                    np.maximum(x, 0.0, out=x)
                else:
                    np.tanh(x, out=x)
        return x
