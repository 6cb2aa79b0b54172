"""numpy's BLAS is pinned to one thread where collectors and evaluators run Q forwards; torch's threads are not."""

import numpy as np
import torch

from rrt_ray.config import Config
from rrt_ray.explorer import Explorer
from rrt_ray.learner import QNetwork
from rrt_ray.learner.threads import blas_pinned, blas_threads


def test_blas_pinned_limits_blas_only_and_restores():
    before, torch_before = blas_threads(), torch.get_num_threads()
    with blas_pinned():
        assert blas_threads() and set(blas_threads()) == {1}
        assert torch.get_num_threads() == torch_before  # the learner keeps its intra-op threads
    assert blas_threads() == before


def test_explorer_forwards_run_with_one_blas_thread():
    cfg = Config(env={"id": "MountainCar-v0"}, tree={"n_samples": 64, "rollout_batch": 4})
    weights = QNetwork(2, 3, [256, 256]).get_weights()
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=0, weights=weights)
    seen = []
    q = ex.q

    def spy(obs):
        seen.append(tuple(blas_threads()))
        return q(obs)

    ex.q = spy
    ex.grow(64)
    assert seen and all(set(s) == {1} for s in seen)
    assert np.isfinite(ex.forest.key[: ex.forest.n_nodes]).all()
