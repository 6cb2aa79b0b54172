"""DQN learner (paper §2.2): TD targets from a periodically copied target network, Adam.

Bootstraps through time-limit truncation and not through termination.
"""

from __future__ import annotations

import io

import numpy as np
import torch
import torch.nn.functional as F

from rrt_ray.learner.network import QNetwork, Weights


def td_targets(reward: torch.Tensor, terminated: torch.Tensor, next_q_target: torch.Tensor,
               gamma: float, next_q_online: torch.Tensor | None = None) -> torch.Tensor:
    """y = r + gamma * (1 - terminated) * Q_target(s', a*),  a* = argmax Q_target (or Q_online for double-Q)."""
    if next_q_online is None:
        bootstrap = next_q_target.max(dim=1).values
    else:
        bootstrap = next_q_target.gather(1, next_q_online.argmax(dim=1, keepdim=True)).squeeze(1)
    return reward + gamma * (1.0 - terminated.float()) * bootstrap


class DQNLearner:
    def __init__(self, *, obs_dim: int, n_actions: int, network_cfg, learner_cfg, seed: int):
        torch.manual_seed(seed)
        self.cfg = learner_cfg
        self.activation = network_cfg.activation
        self.q = QNetwork(obs_dim, n_actions, list(network_cfg.hidden), network_cfg.activation)
        self.target = QNetwork(obs_dim, n_actions, list(network_cfg.hidden), network_cfg.activation)
        self.target.load_state_dict(self.q.state_dict())
        self.target.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.q.parameters(), lr=learner_cfg.lr)
        self.updates = 0
        self.version = 0  # bumps on every update; explorers tag samples with it

    def update(self, batch: dict[str, np.ndarray]) -> dict[str, float]:
        obs = torch.as_tensor(batch["obs"])
        action = torch.as_tensor(batch["action"]).long()
        reward = torch.as_tensor(batch["reward"])
        next_obs = torch.as_tensor(batch["next_obs"])
        terminated = torch.as_tensor(batch["terminated"])
        with torch.no_grad():
            next_q_target = self.target(next_obs)
            next_q_online = self.q(next_obs) if self.cfg.double_q else None
            y = td_targets(reward, terminated, next_q_target, self.cfg.gamma, next_q_online)
        q_taken = self.q(obs).gather(1, action[:, None]).squeeze(1)
        loss = F.mse_loss(q_taken, y) if self.cfg.loss == "mse" else F.smooth_l1_loss(q_taken, y)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.cfg.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.q.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.updates += 1
        self.version += 1
        if self.updates % self.cfg.target_update_every == 0:
            self.target.load_state_dict(self.q.state_dict())
        return {"learner/td_loss": loss.item(), "learner/q_mean": q_taken.detach().mean().item()}

    def get_weights(self) -> tuple[int, Weights]:
        return self.version, self.q.get_weights()

    def set_weights(self, weights: Weights) -> None:
        self.q.set_weights(weights)
        self.target.set_weights(weights)

    def save(self) -> bytes:
        buf = io.BytesIO()
        torch.save({"q": self.q.state_dict(), "target": self.target.state_dict(),
                    "optimizer": self.optimizer.state_dict(), "updates": self.updates,
                    "version": self.version, "torch_rng": torch.get_rng_state()}, buf)
        return buf.getvalue()

    def restore(self, blob: bytes) -> None:
        state = torch.load(io.BytesIO(blob), weights_only=True)
        self.q.load_state_dict(state["q"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates, self.version = int(state["updates"]), int(state["version"])
        torch.set_rng_state(state["torch_rng"])
