"""How long an explorer actor takes to come up, against a bare Ray actor: the floor, in the same run.

Each round starts, in turn, (1) a bare actor that imports nothing (the floor: Ray's own cost of a worker
process), (2) the same actor importing torch (what each explorer actor paid before they stopped importing it),
and (3) our explorer actor (`make_pool("rrt", ...)` with one actor, up to its first grown transition), and
kills each before the next. Alternating rounds, so load from other processes lands on all three; we print the
median seconds from creation to the first reply and each one's ratio to the floor.

    .venv/bin/python benchmarks/actor_startup.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time

import numpy as np
import ray


@ray.remote(num_cpus=1)
class Bare:
    def ready(self, with_torch: bool) -> int:
        if with_torch:
            import torch  # noqa: F401

        return os.getpid()


def bare(with_torch: bool) -> float:
    t0 = time.perf_counter()
    actor = Bare.remote()
    ray.get(actor.ready.remote(with_torch))
    elapsed = time.perf_counter() - t0
    ray.kill(actor)
    return elapsed


def explorer(cfg, weights) -> float:
    from rrt_ray.distributed.pool import make_pool

    t0 = time.perf_counter()
    with make_pool("rrt", cfg, np.random.SeedSequence(0).spawn(1), weights=weights, version=0) as pool:
        assert len(pool.grow(1)) == 1
        elapsed = time.perf_counter() - t0
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    from rrt_ray.config import build_config

    from rrt_ray.learner.network import QNetwork

    cfg = build_config({}, {"explorer.num_actors": 1})  # CartPole, the paper's Q-guided forest
    # the guide's weights as the learner ships them (this driver's torch import is not what is timed: actors are
    # processes of their own)
    weights = QNetwork(4, 2, list(cfg.network.hidden), cfg.network.activation).get_weights()
    ray.init(address="local", num_cpus=2, include_dashboard=False,
             _temp_dir=tempfile.mkdtemp(prefix="rrt-bench-", dir="/tmp"))  # short: Ray's socket paths
    times = {"bare actor (the floor)": [], "bare actor importing torch": [], "explorer actor, first transition": []}
    try:
        bare(False)  # Ray's first actor warms its worker pool: not timed
        for _ in range(args.rounds):
            times["bare actor (the floor)"].append(bare(False))
            times["bare actor importing torch"].append(bare(True))
            times["explorer actor, first transition"].append(explorer(cfg, weights))
    finally:
        ray.shutdown()
    floor = statistics.median(times["bare actor (the floor)"])
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; {args.rounds} rounds")
    print("| actor | median s to first reply | / floor |")
    print("|---|---|---|")
    for name, ts in times.items():
        print(f"| {name} | {statistics.median(ts):.2f} | {statistics.median(ts) / floor:.2f} |")


if __name__ == "__main__":
    main()
