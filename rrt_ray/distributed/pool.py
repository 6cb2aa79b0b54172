"""Collection backends: the same `grow / set_weights / stats` over inline workers or Ray actors.

Only this module knows whether collection is inline (`explorer.num_actors: 0`) or distributed.
"""

from __future__ import annotations

import numpy as np

from rrt_ray.distributed.collect import InlinePool, worker_factory


def make_pool(kind: str, cfg, seeds: list[np.random.SeedSequence], **kw):
    factories = [worker_factory(kind, cfg, s, **kw) for s in seeds]
    if cfg.explorer.num_actors == 0:
        return InlinePool(factories)
    from rrt_ray.distributed.ray_pool import RayPool  # Ray only when asked for

    return RayPool(kind, cfg, seeds, **kw)
