"""Collection backends: one `CollectionPool` interface over inline workers or Ray actors.

Only this module knows whether collection is inline (`explorer.num_actors: 0`) or distributed.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rrt_ray.distributed.collect import CollectionPool, InlinePool, worker_factory


def make_pool(kind: str, cfg, seeds: list[np.random.SeedSequence],
              on_restart: Callable[[dict], None] | None = None, **kw) -> CollectionPool:
    """One collector of `kind` per seed; on_restart hears of each Ray actor restart (inline workers never restart)."""
    factories = [worker_factory(kind, cfg, s, **kw) for s in seeds]  # an unknown kind fails here, in both modes
    if cfg.explorer.num_actors == 0:
        return InlinePool(factories)
    from rrt_ray.distributed.ray_pool import RayPool  # Ray only when asked for

    return RayPool(kind, cfg, seeds, on_restart=on_restart, **kw)
