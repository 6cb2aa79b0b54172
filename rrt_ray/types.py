"""The one message that crosses from explorer to learner: a frozen batch of transition arrays."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True)
class Transitions:
    obs: np.ndarray  # (n, obs_dim) float32
    action: np.ndarray  # (n,) int64
    reward: np.ndarray  # (n,) float32, the training reward (shaped if shaping is on)
    next_obs: np.ndarray  # (n, obs_dim) float32
    terminated: np.ndarray  # (n,) bool: a true end, no bootstrap
    truncated: np.ndarray  # (n,) bool: the time limit, bootstraps
    weights_version: np.ndarray  # (n,) int32: Q-weights version the sample was collected with
    node: np.ndarray  # (n,) int64: id of the state the transition reaches (unique per collector)
    parent: np.ndarray  # (n,) int64: id of the state it starts from; edges form a forest (tree returns)

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def empty(cls, obs_dim: int) -> "Transitions":
        return cls(
            obs=np.zeros((0, obs_dim), np.float32),
            action=np.zeros(0, np.int64),
            reward=np.zeros(0, np.float32),
            next_obs=np.zeros((0, obs_dim), np.float32),
            terminated=np.zeros(0, bool),
            truncated=np.zeros(0, bool),
            weights_version=np.zeros(0, np.int32),
            node=np.zeros(0, np.int64),
            parent=np.zeros(0, np.int64),
        )

    @classmethod
    def concatenate(cls, parts: list["Transitions"]) -> "Transitions":
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def first(self, n: int) -> "Transitions":
        return type(self)(**{f.name: getattr(self, f.name)[:n] for f in fields(self)})
