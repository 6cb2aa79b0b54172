"""A real Ray for the integration tier: 2 CPUs, started once, with a temp dir of its own.

With RAY_ADDRESS set the tests attach to that cluster instead. A test that needs a different
Ray (the two-node cluster) shuts this one down; the next test that asks for it starts it again.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

_started: list[str] = []  # temp dirs of the local instances this session started


def _ensure_ray():
    import ray

    if ray.is_initialized():
        return ray
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if os.environ.get("RAY_ADDRESS"):
        ray.init()
    else:
        # short path: Ray's socket names must stay under 107 characters
        tmp = tempfile.mkdtemp(prefix="rrt-ray-", dir="/tmp")
        _started.append(tmp)
        ray.init(address="local", num_cpus=2, include_dashboard=False, _temp_dir=tmp)
    return ray


@pytest.fixture
def ray_local():
    """The session's Ray (started on first use); yields the `ray` module."""
    yield _ensure_ray()


@pytest.fixture(scope="module")
def ray_module():
    """`ray_local` for a module-scoped fixture (a run several tests share)."""
    yield _ensure_ray()


@pytest.fixture(scope="session", autouse=True)
def _shutdown_ray_at_end():
    yield
    import sys

    if "ray" in sys.modules:
        import ray

        if ray.is_initialized():
            ray.shutdown()
    for tmp in _started:
        shutil.rmtree(tmp, ignore_errors=True)
