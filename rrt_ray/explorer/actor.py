"""The Ray shell around one collector (Explorer, RandomWalkCollector or EpsilonGreedyCollector).

The only explorer module that imports Ray. The shell holds a collector built by a recipe
`make(version, weights)`, so one actor class serves every arm; the weights arrive as a top-level
ObjectRef (resolved by Ray, shared by every actor). The driver's `build` call creates the collector
for each life of the actor: the first, and every one after a restart, re-seeded and re-synced.
"""

from __future__ import annotations

import os

import ray

from rrt_ray.learner.threads import pin_blas_for_process


class NotBuilt(RuntimeError):
    """A call reached a life of the actor that the driver has not built yet (a restart it has not seen)."""


class ExplorerShell:
    def __init__(self):
        # actors share the machine's cores with each other and the learner: numpy's BLAS (the explorers' Q
        # forwards) at one thread. No torch here (~2 s of imports per actor): Ray's OMP_NUM_THREADS covers a
        # plug-in env that brings it
        pin_blas_for_process(1)
        # built by the driver's first call, not here: a Ray restart re-runs __init__ with no
        # object-store arguments to lose, and the driver's `build` then re-seeds and re-syncs it
        self.worker = None

    def build(self, make, version: int, weights) -> int:
        """A collector for this life (its own seed) holding the learner's current weights; returns the pid."""
        self.worker = make(version, weights)
        return os.getpid()

    @property
    def _worker(self):
        if self.worker is None:
            raise NotBuilt("explorer actor restarted and not yet built")
        return self.worker

    def grow(self, n: int, epsilon: float | None = None):
        """(transitions, stats) of n new steps; epsilon, if given, is set first (the dqn arm's chunks)."""
        if epsilon is not None:
            self._worker.set_epsilon(epsilon)
        return self._worker.grow(n), self._worker.stats()

    def set_weights(self, version: int, weights) -> None:
        if self.worker is not None:  # a publish that reached a restarted life before its build: build has newer
            self.worker.set_weights(version, weights)

    def call(self, method: str, *args):
        return getattr(self._worker, method)(*args)

    def restore(self, state: dict) -> dict:
        """Back to a checkpointed state; its stats come back from the same task, so the driver counts the
        restored forest even if this life dies before its next grow returns."""
        self._worker.set_state(state)
        return self._worker.stats()

    def stats(self) -> dict:
        return self._worker.stats()

    def where(self) -> dict:
        return {"pid": os.getpid(), "node_id": ray.get_runtime_context().get_node_id()}


# max_task_retries=0: a grow lost with its process is re-requested by the driver after it has
# re-seeded the actor, so no chunk is silently replayed with the first life's seed and stale weights
ExplorerActor = ray.remote(max_task_retries=0)(ExplorerShell)
