"""A plain function on Ray tasks of its own CPUs: the thin shell learner.restarts' extra learners train in.

    with RayTasks(fn, cpus=1) as tasks:   # fn: a module-level function (the worker imports it by name)
        ref = tasks.submit(*args)          # starts now, beside whatever the caller does meanwhile
        value = tasks.result(ref)          # its return value; an exception it raised is re-raised here
Leaving the block cancels what has not finished, so a run that fails leaves no task behind. Inside a Tune
trial the tasks land in the trial's placement group (tune.tuner.resources gives them their bundles).
"""

from __future__ import annotations

from typing import Any, Callable

from rrt_ray.distributed.ray_start import start_ray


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
