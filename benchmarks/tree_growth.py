"""Tree growth speed vs the floor measured in the same run.

floor = one set-state + step of the env, plus one [256, 256] Q forward (numpy, batch 1) per sample:
the work any implementation of Algorithm 1 must do. We print samples/s, the ratio to the floor,
per-sample cost at N vs at 2k (a quadratic term would show here), and bytes per node.

    .venv/bin/python benchmarks/tree_growth.py [--sizes 2000 8000 50000] [--envs MountainCar-v0 Acrobot-v1]
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.explorer import Explorer
from rrt_ray.learner import NumpyQ, QNetwork


def floor_us(env, q: NumpyQ, n: int = 3000) -> float:
    rng = np.random.default_rng(0)
    state, _ = env.reset(0)
    elapsed = 0
    t = time.perf_counter()
    for _ in range(n):
        res = env.step_from(state, elapsed, int(rng.integers(env.n_actions)))
        q(res.obs[None])
        state, elapsed = (res.state, elapsed + 1) if not (res.terminated or res.truncated) else (env.reset(0)[0], 0)
    return (time.perf_counter() - t) / n * 1e6


def grow_us(env_id: str, n: int, batch: int, weights) -> tuple[float, float]:
    cfg = Config(env={"id": env_id}, tree={"n_samples": n, "rollout_batch": batch})
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=0, weights=weights)
    t = time.perf_counter()
    ex.grow(n)
    return (time.perf_counter() - t) / n * 1e6, ex.forest.nbytes() / ex.forest.n_nodes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 8000, 50000])
    ap.add_argument("--envs", nargs="+", default=["MountainCar-v0", "Acrobot-v1"])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16], help="tree.rollout_batch values (1 = exact Algorithm 1)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"# tree growth, 1 thread, {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print("| env | rollout_batch | N | samples/s | floor samples/s | time / floor | cost per sample vs N=first | bytes/node |")
    print("|---|---|---|---|---|---|---|---|")
    for env_id in args.envs:
        env = make_env(Config(env={"id": env_id}).env)
        weights = QNetwork(env.obs_dim, env.n_actions, [256, 256]).get_weights()
        q = NumpyQ(weights)
        for batch in args.batches:
            first = None
            for n in args.sizes:
                floor = floor_us(env, q)  # re-measured beside each size: noise on a shared machine cancels
                per, nbytes = grow_us(env_id, n, batch, weights)
                first = first or per
                print(f"| {env_id} | {batch} | {n} | {1e6 / per:,.0f} | {1e6 / floor:,.0f} | {per / floor:.2f} | "
                      f"{per / first:.2f} | {nbytes:.0f} |", flush=True)


if __name__ == "__main__":
    main()
