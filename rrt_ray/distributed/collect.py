"""What both collection backends share, and the inline one.

`worker_factory` (one collector of a kind), `split` (n over the workers), `RESTARTS` (the run's
actor-restart tally) and `InlinePool`; `ray_pool.RayPool` is the same interface on Ray actors, and
`pool.make_pool` picks between them.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rrt_ray.explorer import EpsilonGreedyCollector, Explorer, RandomWalkCollector
from rrt_ray.types import Transitions


def worker_factory(kind: str, cfg, seed: np.random.SeedSequence, weights=None, version: int = 0,
                   goal_on_termination: bool = True) -> Callable[[], object]:
    """A picklable-enough recipe for one collector of `kind` (rrt | random | epsilon_greedy)."""
    common = dict(env_cfg=cfg.env, seed=seed, reset_seed_limit=cfg.eval.seed_base, activation=cfg.network.activation)
    if kind == "rrt":
        return lambda: Explorer(tree_cfg=cfg.tree, weights=weights, version=version,
                                goal_on_termination=goal_on_termination, **common)
    if kind == "random":
        return lambda: RandomWalkCollector(**common)
    if kind == "epsilon_greedy":
        return lambda: EpsilonGreedyCollector(weights=weights, version=version,
                                              epsilon=cfg.baselines.epsilon_start, **common)
    raise ValueError(f"unknown collector kind {kind!r}")


class RestartLog:
    """Every explorer-actor restart in this process: pools come and go, the run's tally stays."""

    def __init__(self):
        self.events: list[dict] = []

    @property
    def count(self) -> int:
        return len(self.events)


RESTARTS = RestartLog()  # RayPool appends; run() reports it in the summary


def split(n: int, parts: int) -> list[int]:
    """n as `parts` near-equal shares that sum to n exactly."""
    base, extra = divmod(n, parts)
    return [base + (i < extra) for i in range(parts)]


class InlinePool:
    """Collectors living in this process: easy to debug, deterministic, the 2-core default."""

    def __init__(self, factories: list[Callable[[], object]]):
        self.workers = [make() for make in factories]

    def grow(self, n: int) -> Transitions:
        parts = [w.grow(k) for w, k in zip(self.workers, split(n, len(self.workers))) if k]
        return Transitions.concatenate(parts)

    def set_weights(self, version: int, weights) -> None:
        for w in self.workers:
            w.set_weights(version, weights)

    def call(self, method: str, *args):
        return [getattr(w, method)(*args) for w in self.workers]

    def restore(self, states: list[dict]) -> None:
        for w, state in zip(self.workers, states):
            w.set_state(state)

    def stats(self) -> list[dict]:
        return [w.stats() for w in self.workers]

    def close(self) -> None:
        pass
