"""What both collection backends share, and the inline one.

`CollectionPool` (the interface the arms collect through), `worker_factory` (one collector of a kind),
`split` (n over the workers) and `InlinePool`; `ray_pool.RayPool` is the same interface on Ray actors,
and `pool.make_pool` picks between them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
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


def split(n: int, parts: int) -> list[int]:
    """n as `parts` near-equal shares that sum to n exactly."""
    base, extra = divmod(n, parts)
    return [base + (i < extra) for i in range(parts)]


class CollectionPool(ABC):
    """Collectors (forests, random walks, epsilon-greedy) behind one interface, wherever they run.

    Lockstep:  grow(n)                 n transitions split exactly over the workers, in worker order
    Requests:  submit(i, n)            ask worker i for n transitions (the online loop keeps one per worker)
               collect(timeout)        the requests that are done, waiting up to timeout for the first
               drain()                 every request already being grown, starting none that waits
               pending(i)              transitions requested and not yet collected (of worker i, or all)
    Each pool counts its own worker restarts (`restarts`, `restart_counts`); `on_restart`, if given, hears of
    each one as it happens (the run's tally, arms/context.Context.restart_events).
    A pool is a context manager: leaving the block closes it, on an error too (a Tune actor reused for the next
    trial must not keep this one's explorer actors, which hold its placement group's CPUs).
    """

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    @abstractmethod
    def live(self) -> list[int]:
        """The workers that can still grow."""

    @abstractmethod
    def submit(self, i: int, n: int, epsilon: float | None = None) -> None: ...

    @abstractmethod
    def collect(self, timeout: float | None = None) -> list[tuple[int, Transitions]]: ...

    @abstractmethod
    def drain(self) -> list[tuple[int, Transitions]]: ...

    @abstractmethod
    def pending(self, i: int | None = None) -> int: ...

    @abstractmethod
    def grow(self, n: int, epsilon: float | None = None) -> Transitions: ...

    @abstractmethod
    def set_weights(self, version: int, weights) -> None: ...

    @abstractmethod
    def call(self, method: str, *args) -> list: ...

    @abstractmethod
    def restore(self, states: list[dict], restarts: list[int] = ()) -> None:
        """Each worker back to its checkpointed state; `restarts`: each worker's restart count when it was taken."""

    @abstractmethod
    def stats(self) -> list[dict]: ...

    @property
    @abstractmethod
    def restarts(self) -> int:
        """Worker restarts in this pool's life."""

    @property
    @abstractmethod
    def restart_counts(self) -> list[int]:
        """Each worker's restarts (what a checkpoint keeps; [] where workers never restart)."""

    @abstractmethod
    def close(self) -> None: ...


class InlinePool(CollectionPool):
    """Collectors living in this process: easy to debug, deterministic, the 2-core default.

    A submitted request is grown when it is collected, with the weights the workers hold then: the
    driver does one thing at a time, so nothing grows in the background and `drain` has nothing to wait for."""

    def __init__(self, factories: list[Callable[[], object]]):
        self.workers = [make() for make in factories]
        self._queued: list[tuple[int, int, float | None]] = []  # (worker, n, epsilon), in submission order

    @property
    def live(self) -> list[int]:
        return list(range(len(self.workers)))

    def submit(self, i: int, n: int, epsilon: float | None = None) -> None:
        self._queued.append((i, n, epsilon))

    def collect(self, timeout: float | None = None) -> list[tuple[int, Transitions]]:
        queued, self._queued = self._queued, []
        return [(i, self._grow_one(i, n, eps)) for i, n, eps in queued]

    def drain(self) -> list[tuple[int, Transitions]]:
        return []  # a queued request has not started: it is grown at the next collect

    def pending(self, i: int | None = None) -> int:
        return sum(n for j, n, _ in self._queued if i is None or j == i)

    def _grow_one(self, i: int, n: int, epsilon: float | None) -> Transitions:
        if epsilon is not None:
            self.workers[i].set_epsilon(epsilon)
        return self.workers[i].grow(n)

    def grow(self, n: int, epsilon: float | None = None) -> Transitions:
        parts = [self._grow_one(i, k, epsilon) for i, k in enumerate(split(n, len(self.workers))) if k]
        return Transitions.concatenate(parts)

    def set_weights(self, version: int, weights) -> None:
        for w in self.workers:
            w.set_weights(version, weights)

    def call(self, method: str, *args):
        return [getattr(w, method)(*args) for w in self.workers]

    def restore(self, states: list[dict], restarts: list[int] = ()) -> None:
        for w, state in zip(self.workers, states):
            w.set_state(state)

    def stats(self) -> list[dict]:
        return [w.stats() for w in self.workers]

    @property
    def restarts(self) -> int:
        return 0  # a worker in this process does not die alone: an error ends the run

    @property
    def restart_counts(self) -> list[int]:
        return []

    def close(self) -> None:
        pass
