"""A plain function on Ray tasks of its own CPUs: the thin shell learner.restarts' extra learners train in.

    with RayTasks(fn, cpus=1) as tasks:   # fn: a module-level function (the worker imports it by name)
        ref = tasks.submit(*args)          # starts now, beside whatever the caller does meanwhile
        value = tasks.result(ref)          # its return value; an exception it raised is re-raised here
Leaving the block cancels what has not finished, so a run that fails leaves no task behind. Inside a Tune
trial the tasks land in the trial's placement group (tune.tuner.resources gives them their bundles).
`learners_on_ray(cfg)` says whether a run's later learners go to such tasks (the same rule for the run, its
memory estimate and its Tune bundles).
"""

from __future__ import annotations

import os
import sys
from typing import Any, Callable

from rrt_ray.distributed.ray_start import start_ray, usable_cpus


class RayTasks:
    def __init__(self, fn: Callable, cpus: float = 1.0):
        import ray

        start_ray()  # attaches to, or leaves alone, a Ray that is already up
        self._ray = ray
        self._remote = ray.remote(num_cpus=cpus)(fn)
        self._pending: list = []

    def submit(self, *args: Any):
        ref = self._remote.remote(*args)
        self._pending.append(ref)
        return ref

    def result(self, ref) -> Any:
        try:
            return self._ray.get(ref)
        finally:
            self._pending.remove(ref)

    def __enter__(self) -> "RayTasks":
        return self

    def __exit__(self, *exc) -> None:
        for ref in self._pending:
            self._ray.cancel(ref, force=True)
        self._pending.clear()


def learners_on_ray(cfg) -> bool:
    """Whether the rrt arm trains learner.restarts' learners 2..R on Ray tasks of one CPU each while this process
    trains the first (learner.parallel_restarts): when there are CPUs for them (2 or more here, or a Ray already
    up: a cluster, a Tune trial whose placement group holds their bundles)."""
    if cfg.learner.restarts < 2 or not cfg.learner.parallel_restarts or "rrt" not in cfg.run.arms:
        return False
    return bool(os.environ.get("RAY_ADDRESS")) or _ray_is_up() or usable_cpus() >= 2


def _ray_is_up() -> bool:
    ray = sys.modules.get("ray")
    return ray is not None and ray.is_initialized()
