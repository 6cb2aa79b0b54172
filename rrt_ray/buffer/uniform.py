"""Uniform replay: a fixed pool (never overwrites: the tree, the fixed_buffer arm) or a circular buffer (dqn arm)."""

from __future__ import annotations

import numpy as np

from rrt_ray.types import Transitions

_FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated", "weights_version", "node", "parent")


class UniformReplay:
    def __init__(self, capacity: int, obs_dim: int, circular: bool = False):
        self.capacity = int(capacity)
        self.circular = circular
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.terminated = np.zeros(capacity, bool)
        self.truncated = np.zeros(capacity, bool)
        self.weights_version = np.zeros(capacity, np.int32)
        self.node = np.zeros(capacity, np.int64)
        self.parent = np.zeros(capacity, np.int64)
        self.size = 0
        self.cursor = 0
        self.added = 0  # every transition ever added, overwritten ones included

    def __len__(self) -> int:
        return self.size

    def add(self, t: Transitions) -> None:
        n = len(t)
        if n == 0:
            return
        if not self.circular and self.size + n > self.capacity:
            raise ValueError(f"buffer full: {self.size} + {n} > capacity {self.capacity} (fixed pool)")
        if n > self.capacity:  # only the newest fit
            t = Transitions(**{f: getattr(t, f)[-self.capacity:] for f in _FIELDS})
            n = self.capacity
        idx = (self.cursor + np.arange(n)) % self.capacity
        for f in _FIELDS:
            getattr(self, f)[idx] = getattr(t, f)
        self.cursor = int((self.cursor + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        self.added += n

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        batch = {f: getattr(self, f)[idx] for f in _FIELDS}
        batch["index"] = idx  # slot numbers, for per-slot targets kept beside the buffer (tree returns)
        return batch

    def contents(self) -> Transitions:
        """The stored transitions, oldest first."""
        if self.size < self.capacity:
            idx = np.arange(self.size)
        else:
            idx = (self.cursor + np.arange(self.capacity)) % self.capacity
        return Transitions(**{f: getattr(self, f)[idx].copy() for f in _FIELDS})

    def state_dict(self) -> dict[str, np.ndarray]:
        d = {f: getattr(self, f)[: self.size].copy() for f in _FIELDS}
        d.update(size=np.array(self.size), cursor=np.array(self.cursor), added=np.array(self.added))
        return d

    def load_state_dict(self, d: dict[str, np.ndarray]) -> None:
        self.size, self.cursor, self.added = int(d["size"]), int(d["cursor"]), int(d["added"])
        for f in _FIELDS:
            getattr(self, f)[: self.size] = d[f]
