"""The Q-network (paper: MLP [256, 256] relu) in torch, for learning; `numpy_q.NumpyQ` runs its weights."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from rrt_ray.learner import egocentric as ego
from rrt_ray.learner.numpy_q import Weights


def input_affine(low, high, obs_dim: int) -> tuple[np.ndarray, np.ndarray]:
    """(offset, scale) mapping each bounded observation dimension onto [-1, 1]; unbounded ones pass."""
    low = np.broadcast_to(np.asarray(low, np.float64), (obs_dim,))
    high = np.broadcast_to(np.asarray(high, np.float64), (obs_dim,))
    bounded = np.isfinite(low) & np.isfinite(high) & (high > low)
    low, high = np.where(bounded, low, -1.0), np.where(bounded, high, 1.0)  # no inf - inf on the way
    return ((low + high) / 2).astype(np.float32), (2.0 / (high - low)).astype(np.float32)


class QNetwork(nn.Module):
    """MLP Q-network. With `input_bounds` the inputs are scaled onto [-1, 1] inside the module (a
    velocity of 0.07 and a position of 1.2 then weigh alike); `get_weights` folds that scaling into the
    first layer, so every consumer (explorers, evaluator, RLlib) sees a plain MLP on raw observations."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: list[int], activation: str = "relu",
                 input_bounds: tuple[np.ndarray, np.ndarray] | None = None, fourier_features: int = 0,
                 fourier_scale: float = 10.0, ego_spec: np.ndarray | None = None):
        """fourier_features F > 0: the (scaled) input first goes through fixed random Fourier features
        [sin(Bx), cos(Bx)], B ~ N(0, scale^2) (F, obs_dim), drawn from torch's generator; a smooth MLP on a
        low-dimensional state cannot draw sharp edges (doorways, walls) otherwise. ego_spec: the grid
        observation's layout (`egocentric.grid_spec`); the MLP then sees the egocentric view of its 0/1 cells,
        unscaled (input_bounds is not used)."""
        super().__init__()
        self.ego = ego_spec is not None
        if self.ego:
            if fourier_features:
                raise ValueError("egocentric input: no Fourier features on top of it")
            input_bounds = None
            spec = np.asarray(ego_spec, np.int64)
            self.register_buffer(ego.SPEC_KEY, torch.as_tensor(spec))  # persistent: the weights carry the view
            agent, direction = ego.locate(spec)
            self.ego_agent, self.ego_dir = agent, direction
            self.register_buffer("ego_table", torch.as_tensor(ego.table(spec)), persistent=False)
        offset, scale = input_affine(*input_bounds, obs_dim) if input_bounds is not None else (
            np.zeros(obs_dim, np.float32), np.ones(obs_dim, np.float32))
        self.register_buffer("input_offset", torch.as_tensor(offset), persistent=False)
        self.register_buffer("input_scale", torch.as_tensor(scale), persistent=False)
        self.scaled = input_bounds is not None
        act = {"relu": nn.ReLU, "tanh": nn.Tanh}[activation]
        layers: list[nn.Module] = []
        width = ego.view_dim(ego_spec) if self.ego else obs_dim
        self.fourier = fourier_features > 0
        if self.fourier:  # persistent: the target network copies it with the weights
            self.register_buffer("features", torch.randn(fourier_features, obs_dim) * fourier_scale)
            width = 2 * fourier_features
        for h in hidden:
            layers += [nn.Linear(width, h), act()]
            width = h
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)
        self.activation = activation

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.ego:
            idx = self.ego_table[obs[:, self.ego_agent].argmax(dim=1) * 4 + obs[:, self.ego_dir].argmax(dim=1)]
            pad = obs.new_zeros(len(obs), 2)
            pad[:, 1] = 1.0
            obs = torch.cat([obs, pad], dim=1).gather(1, idx)
        if self.scaled:
            obs = (obs - self.input_offset) * self.input_scale
        if self.fourier:
            h = obs @ self.features.T
            obs = torch.cat([torch.sin(h), torch.cos(h)], dim=1)
        return self.net(obs)

    def get_weights(self) -> Weights:
        """The function on raw observations: W' = W diag(s), b' = b - W' o."""
        weights = {k: v.detach().cpu().numpy().copy() for k, v in self.state_dict().items()}
        if self.fourier:  # scaling folded into the features' phases instead: B((x - o)s) = (Bs)x - (Bs)o
            b = weights.pop("features").astype(np.float64)
            scale = self.input_scale.numpy() if self.scaled else np.ones(b.shape[1], np.float32)
            offset = self.input_offset.numpy() if self.scaled else np.zeros(b.shape[1], np.float32)
            b_raw = b * scale[None, :]
            weights["features.weight"] = b_raw.astype(np.float32)
            weights["features.bias"] = (-b_raw @ offset).astype(np.float32)
            return weights
        if self.scaled:
            w, b = weights["net.0.weight"], weights["net.0.bias"]
            w_raw = (w.astype(np.float64) * self.input_scale.numpy()[None, :])
            weights["net.0.bias"] = (b - w_raw @ self.input_offset.numpy()).astype(b.dtype)
            weights["net.0.weight"] = w_raw.astype(w.dtype)
        return weights

    def set_weights(self, weights: Weights) -> None:
        """Inverse of `get_weights`."""
        weights = {k: np.array(v) for k, v in weights.items()}
        if self.fourier:
            b_raw = weights.pop("features.weight").astype(np.float64)
            weights.pop("features.bias")
            scale = self.input_scale.numpy() if self.scaled else np.ones(b_raw.shape[1], np.float32)
            weights["features"] = (b_raw / scale[None, :]).astype(np.float32)
        elif self.scaled:
            w_raw, b_raw = weights["net.0.weight"], weights["net.0.bias"]
            weights["net.0.bias"] = (b_raw + w_raw.astype(np.float64) @ self.input_offset.numpy()).astype(b_raw.dtype)
            weights["net.0.weight"] = (w_raw.astype(np.float64) / self.input_scale.numpy()[None, :]).astype(w_raw.dtype)
        self.load_state_dict({k: torch.as_tensor(v) for k, v in weights.items()})
