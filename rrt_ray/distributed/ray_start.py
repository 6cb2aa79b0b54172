"""The one place rrt-ray starts Ray (or attaches to it): `start_ray()`; every arm, pool and sweep calls it.

    RAY_ADDRESS set     attach (a job, a cluster): the cluster decides its own resources, num_cpus would raise
    Ray already up      leave it (a Tune trial, a test's own cluster)
    otherwise           a new local instance (address="local": never attach by accident to another
                        `ray start` on this machine), sized to the CPUs this process may use
Ray itself is imported only inside `start_ray`, so sizing checks (`usable_cpus`) need no Ray.
"""

from __future__ import annotations

import os


def usable_cpus() -> int:
    """The CPUs this process may run on (its affinity mask: a container or `taskset` limit), not the machine's."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity masks on this platform (macOS)
        return os.cpu_count() or 1


def start_ray() -> bool:
    """Attach to RAY_ADDRESS if set, else start a local Ray sized by usable_cpus(). True if this call started it
    (the caller then shuts it down)."""
    import ray

    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    # attaching: the cluster decides its own resources (num_cpus would raise there)
    local = {} if os.environ.get("RAY_ADDRESS") else dict(address="local", num_cpus=usable_cpus(),
                                                         include_dashboard=False)
    ray.init(**local)
    return True
