"""DQN learner (paper §2.2): TD targets from a periodically copied target network, Adam.

Bootstraps through time-limit truncation and not through termination. Options for offline data
(all off by default, the paper's learner): graph-value targets or lower bounds (`learner.target`,
the batch then carries `graph_target`), a large-margin loss on the forest's goal paths, and targets
clipped to the return bounds the rewards allow.
"""

from __future__ import annotations

import io
import math

import numpy as np
import torch
import torch.nn.functional as F

from rrt_ray.errors import DivergenceError
from rrt_ray.learner.network import QNetwork
from rrt_ray.learner.numpy_q import Weights


def td_targets(reward: torch.Tensor, terminated: torch.Tensor, next_q_target: torch.Tensor,
               gamma: float, next_q_online: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + gamma * (1 - terminated) * Q_target(s', a*),  a* = argmax Q_target (or Q_online for double-Q)."""
    if next_q_online is None:
        bootstrap = next_q_target.max(dim=1).values
    else:
        bootstrap = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    return reward + gamma * (1.0 - terminated.float()) * bootstrap


def value_targets(td: torch.Tensor, graph_target: torch.Tensor | None, mode: str) -> torch.Tensor:
    """td: the TD target; graph_target: r + gamma V(s') from the forest's graph values (see graph_values)."""
    if mode == "td":
        return td
    if graph_target is None:
        raise ValueError(f"learner.target={mode!r} needs the batch's graph_target")
    if mode == "graph":
        return graph_target
    return torch.maximum(td, graph_target)  # td_graph_bound: a real return is a lower bound


def margin_loss(q_all: torch.Tensor, expert_action: torch.Tensor, margin: float,
                expert_mask: torch.Tensor | None = None) -> torch.Tensor:
    """DQfD's large-margin loss: max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E); zero once a_E leads by margin.
    expert_mask (n, A): every action the expert rates equally best (the graph's ties, a_E among them); then
    max_a [Q(s, a) + margin * (a not expert)] - max over the expert actions of Q(s, a), so no tie is pushed apart."""
    if expert_mask is None:
        expert_mask = torch.zeros_like(q_all, dtype=torch.bool).scatter_(1, expert_action[:, None], True)
    bonus = torch.where(expert_mask, 0.0, margin)
    best_expert = torch.where(expert_mask, q_all, -torch.inf).max(dim=1).values
    return ((q_all + bonus).max(dim=1).values - best_expert).mean()


def learning_rate(cfg, update: int, total: int) -> float:
    """lr for the update after `update` updates: linear from lr to lr * lr_final over `total` updates."""
    progress = min(update / max(total - 1, 1), 1.0)
    return cfg.lr * (1.0 - (1.0 - cfg.lr_final) * progress)


def divergence(update: int, values: dict[str, float], limit: float | None) -> DivergenceError | None:
    """The first of `values` that diverged: a non-finite value, or a Q value (not the loss) beyond `limit`
    (learner.divergence_limit; None: only non-finite values count)."""
    for name, v in values.items():
        if not math.isfinite(v):
            return DivergenceError(update=update, quantity=name, value=v)
        if limit is not None and name != "learner/td_loss" and abs(v) > limit:
            return DivergenceError(update=update, quantity=name, value=v, limit=limit)
    return None


class DQNLearner:
    def __init__(self, *, obs_dim: int, n_actions: int, network_cfg, learner_cfg, seed: int,
                 q_bounds: tuple[float, float] | None = None, value_target: str | None = None,
                 input_bounds: tuple[np.ndarray, np.ndarray] | None = None, total_updates: int | None = None,
                 grid_spec: np.ndarray | None = None):
        """q_bounds: (lowest, highest) return the rewards allow, if known; tracked, and clips targets
        when learner.clip_targets is on. value_target: overrides learner.target (circular buffers: td).
        input_bounds: the observation space's (low, high), used when network.input_norm is obs_bounds.
        total_updates: what learner.lr_final's schedule spans (default learner.updates; the guide has its own).
        grid_spec: the env's grid observation layout, for network.input_features egocentric."""
        torch.manual_seed(seed)
        self.cfg = learner_cfg
        self.total_updates = total_updates or learner_cfg.updates
        self.value_target = value_target or learner_cfg.target
        self.activation = network_cfg.activation
        bounds = input_bounds if network_cfg.input_norm == "obs_bounds" else None
        if network_cfg.input_norm == "obs_bounds" and bounds is None:
            raise ValueError("network.input_norm=obs_bounds needs the observation space's bounds")
        fourier = (network_cfg.fourier_features if network_cfg.input_features == "fourier" else 0,
                   network_cfg.fourier_scale)
        view = grid_spec if network_cfg.input_features == "egocentric" else None
        if network_cfg.input_features == "egocentric" and view is None:
            raise ValueError("network.input_features=egocentric needs the env's grid_spec")
        self.q = QNetwork(obs_dim, n_actions, list(network_cfg.hidden), network_cfg.activation, bounds, *fourier,
                          ego_spec=view)
        self.target = QNetwork(obs_dim, n_actions, list(network_cfg.hidden), network_cfg.activation, bounds, *fourier,
                               ego_spec=view)
        self.target.load_state_dict(self.q.state_dict())
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=learner_cfg.lr)
        self.q_bounds = q_bounds
        self.q_bound_exceeded_at: int | None = None  # first update whose batch Q left q_bounds
        self.updates = 0
        self.version = 0  # bumps on every update; explorers tag samples with it
        self.diverged: DivergenceError | None = None  # the first divergence (learner.on_divergence: warn goes on)

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        obs = torch.as_tensor(batch["obs"])
        action = torch.as_tensor(batch["action"]).long()
        reward = torch.as_tensor(batch["reward"])
        next_obs = torch.as_tensor(batch["next_obs"])
        terminated = torch.as_tensor(batch["terminated"])
        cfg = self.cfg
        with torch.no_grad():
            graph_target = batch.get("graph_target")
            graph_target = None if graph_target is None else torch.as_tensor(graph_target, dtype=reward.dtype)
            if self.value_target == "graph" and graph_target is not None:
                y = graph_target  # no TD term: the next states' forward passes would go unused
            else:
                next_q_target = self.target(next_obs)
                next_q_online = self.q(next_obs) if cfg.double_q else None
                y = td_targets(reward, terminated, next_q_target, cfg.gamma, next_q_online)
                y = value_targets(y, graph_target, self.value_target)
            if cfg.clip_targets and self.q_bounds is not None:
                y = y.clamp(*self.q_bounds)
        q_all = self.q(obs)
        q_taken = q_all.gather(1, action[:, None]).squeeze(1)
        td_loss = F.mse_loss(q_taken, y) if cfg.loss == "mse" else F.smooth_l1_loss(q_taken, y)
        loss = td_loss
        if cfg.margin_weight > 0 and len(batch.get("expert_obs", ())):
            expert_q = self.q(torch.as_tensor(batch["expert_obs"]))
            mask = batch.get("expert_mask") if cfg.margin_ties else None
            loss = loss + cfg.margin_weight * margin_loss(expert_q, torch.as_tensor(batch["expert_action"]).long(),
                                                          cfg.margin, None if mask is None else torch.as_tensor(mask))
        q_detached = q_all.detach()
        q_max, q_min = q_detached.max().item(), q_detached.min().item()
        # checked before the step: with on_divergence stop, the weights stay those of the last sound update
        self._check(self.updates + 1, {"learner/td_loss": td_loss.item(), "learner/q_max": q_max,
                                       "learner/q_min": q_min, "learner/td_target_max": y.abs().max().item()})
        self.optimizer.zero_grad(set_to_none=True)
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(cfg, self.updates, self.total_updates)
        loss.backward()
        if cfg.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.q.parameters(), cfg.grad_clip)
        self.optimizer.step()
        with torch.no_grad():  # one sum per tensor: a non-finite weight makes its sum non-finite
            weight_sum = torch.stack([p.sum() for p in self.q.parameters()]).sum().item()
        self._check(self.updates + 1, {"learner/weights_sum": weight_sum}, limit=False)
        self.updates += 1
        self.version += 1
        if self.updates % cfg.target_update_every == 0:
            self.target.load_state_dict(self.q.state_dict())
        if self.q_bounds is not None and self.q_bound_exceeded_at is None:
            lo, hi = self.q_bounds
            slack = 0.01 * (hi - lo) + 1e-6
            if q_max > hi + slack or q_min < lo - slack:
                self.q_bound_exceeded_at = self.updates
        return {"learner/td_loss": td_loss.item(), "learner/q_mean": q_taken.detach().mean().item(),
                "learner/q_max": q_max, "learner/q_min": q_min}

    def _check(self, update: int, values: dict[str, float], limit: bool = True) -> None:
        if self.diverged is not None:
            return  # on_divergence warn: reported once
        err = divergence(update, values, self.cfg.divergence_limit if limit else None)
        if err is not None:
            self.diverged = err
            if self.cfg.on_divergence == "stop":
                raise err

    @property
    def n_actions(self) -> int:
        return self.q.net[-1].out_features

    def target_q(self, obs: np.ndarray, chunk: int = 65536) -> np.ndarray:
        """Q_target(obs, a) for every action, (n, A) float64 (the graph values' fill for untried actions)."""
        out = np.empty((len(obs), self.n_actions), np.float64)
        with torch.no_grad():
            for i in range(0, len(obs), chunk):
                out[i:i + chunk] = self.target(torch.as_tensor(obs[i:i + chunk])).numpy()
        return out

    def get_weights(self) -> tuple[int, Weights]:
        return self.version, self.q.get_weights()

    def set_weights(self, weights: Weights) -> None:
        self.q.set_weights(weights)
        self.target.set_weights(weights)

    def save(self) -> bytes:
        buf = io.BytesIO()
        torch.save({"q": self.q.state_dict(), "target": self.target.state_dict(),
                    "optimizer": self.optimizer.state_dict(),
                    "updates": self.updates, "q_bound_exceeded_at": self.q_bound_exceeded_at,
                    "version": self.version, "torch_rng": torch.get_rng_state()}, buf)
        return buf.getvalue()

    def restore(self, blob: bytes) -> None:
        state = torch.load(io.BytesIO(blob), weights_only=True)
        self.q.load_state_dict(state["q"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates, self.version = int(state["updates"]), int(state["version"])
        self.q_bound_exceeded_at = state.get("q_bound_exceeded_at")
        torch.set_rng_state(state["torch_rng"])
