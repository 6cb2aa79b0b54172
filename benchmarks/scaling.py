"""Scaling of distributed collection, measured in one run on this machine.

    collection   samples/s of 1 and 2 explorer actors on MountainCar (K=5, [256, 256] guide), each
                 actor growing the same forest size, one chunk in flight per actor (as the online loop)
    ingest       driver cost per transition: ray.get of an arrived batch, and the merge into the buffer
    broadcast    ray.put + set_weights + load of the [256, 256] Q-net to 2, 4 and 8 actors
    staleness    learner version minus collection version in a short online CartPole run (2 actors)

    .venv/bin/python benchmarks/scaling.py [--per-actor 8000] [--repeats 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rrt_ray.buffer import UniformReplay  # noqa: E402
from rrt_ray.config import build_config  # noqa: E402
from rrt_ray.distributed.pool import make_pool  # noqa: E402
from rrt_ray.learner import QNetwork  # noqa: E402


def guide(obs_dim: int, n_actions: int, hidden=(256, 256)):
    torch.manual_seed(0)
    return QNetwork(obs_dim, n_actions, list(hidden)).get_weights()


def collection(n_actors: int, per_actor: int, chunk: int, seed: int) -> float:
    """Samples/s of n_actors growing per_actor transitions each (actor start-up not timed)."""
    cfg = build_config({}, {"env.id": "MountainCar-v0", "tree.rollout_k": 5, "explorer.num_actors": n_actors,
                            "tree.n_samples": per_actor})
    pool = make_pool("rrt", cfg, np.random.SeedSequence(seed).spawn(n_actors), weights=guide(2, 3), version=0)
    left = {i: per_actor for i in pool.live}
    t0 = time.perf_counter()
    for i in pool.live:
        pool.submit(i, min(chunk, left[i]))
        left[i] -= min(chunk, left[i])
    got = 0
    while pool.pending():
        for i, t in pool.collect():
            got += len(t)
            if left[i]:
                pool.submit(i, min(chunk, left[i]))
                left[i] -= min(chunk, left[i])
    wall = time.perf_counter() - t0
    pool.close()
    assert got == n_actors * per_actor
    return got / wall


def ingest(chunk: int = 250, rounds: int = 400) -> dict[str, float]:
    """µs per transition: fetching an arrived batch from the object store, and merging it."""
    import ray

    cfg = build_config({}, {"explorer.num_actors": 1})
    pool = make_pool("rrt", cfg, [np.random.SeedSequence(0)], weights=guide(4, 2), version=0)
    refs = [pool.slots[0].handle.grow.remote(chunk) for _ in range(8)]
    ray.wait(refs, num_returns=len(refs))
    t0 = time.perf_counter()
    batches = [ray.get(r)[0] for r in refs]
    fetch = (time.perf_counter() - t0) / (len(refs) * chunk)
    pool.close()
    buffer = UniformReplay(chunk * rounds, 4)
    lags = []
    t0 = time.perf_counter()
    for k in range(rounds):
        t = batches[k % len(batches)]
        lags.append(1000 - t.weights_version)  # staleness is logged per merged transition, so it is timed too
        buffer.add(t)
    merge = (time.perf_counter() - t0) / (chunk * rounds)
    return {"fetch_us": fetch * 1e6, "merge_us": merge * 1e6}


def broadcast(n_actors: int, repeats: int = 20) -> float:
    """Median ms from ray.put to every actor holding the new weights (forests of one root each)."""
    import ray

    cfg = build_config({}, {"explorer.num_actors": n_actors, "explorer.cpus_per_actor": 2 / 8})
    weights = guide(4, 2)
    pool = make_pool("rrt", cfg, np.random.SeedSequence(2).spawn(n_actors), weights=weights, version=0)
    times = []
    for v in range(1, repeats + 1):
        t0 = time.perf_counter()
        ref = ray.put(weights)
        ray.get([s.handle.set_weights.remote(v, ref) for s in pool.slots])
        times.append(time.perf_counter() - t0)
    pool.close()
    return float(np.median(times) * 1e3)


def staleness() -> dict:
    from rrt_ray.arms.run import run

    cfg = build_config({}, {"run.arms": ["rrt"], "run.mode": "online", "run.progress": False,
                            "network.hidden": [256, 256], "learner.batch_size": 64, "learner.updates": 1500,
                            "learner.eval_every": 500, "learner.gamma": 0.99, "tree.n_samples": 1500,
                            "tree.metric": "euclidean_state", "tree.temperature": 20.0, "explorer.num_actors": 2,
                            "explorer.grow_chunk": 50, "explorer.sync_every": 50, "explorer.warmup_steps": 300,
                            "eval.episodes": 5})
    with tempfile.TemporaryDirectory() as tmp:
        _, summary = run(cfg, Path(tmp) / "run")
    return {**summary["arms"]["rrt"]["explorer"], "sync_every": 50, "grow_chunk": 50, "updates_per_sample": 1.0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--per-actor", type=int, default=8000, help="transitions each actor grows")
    p.add_argument("--chunk", type=int, default=500, help="transitions per grow call")
    p.add_argument("--repeats", type=int, default=2, help="collection repeats (best kept)")
    p.add_argument("--json", help="also write the figures here")
    args = p.parse_args()
    torch.set_num_threads(1)
    import ray

    from rrt_ray.distributed.ray_start import start_ray

    started = start_ray()
    print(f"Ray: {ray.cluster_resources().get('CPU', 0):.0f} CPUs, {os.cpu_count()} cores on this machine")
    out: dict = {}
    rates = {n: max(collection(n, args.per_actor, args.chunk, seed=r) for r in range(args.repeats)) for n in (1, 2)}
    out["collection_samples_per_s"] = rates
    out["collection_ratio_2_vs_1"] = rates[2] / rates[1]
    # the same total split over 2 actors (smaller forests, cheaper nearest search: flatters scaling)
    half = max(collection(2, args.per_actor // 2, args.chunk, seed=r) for r in range(args.repeats))
    out["collection_same_total_2_actors"] = half
    print(f"collection, MountainCar K=5, {args.per_actor} transitions per actor, chunk {args.chunk}:")
    print(f"  1 actor  {rates[1]:8.0f} samples/s")
    print(f"  2 actors {rates[2]:8.0f} samples/s   ratio {out['collection_ratio_2_vs_1']:.2f}x  (target >= 1.6x)")
    print(f"  2 actors, same total ({args.per_actor} split): {half:.0f} samples/s, ratio {half / rates[1]:.2f}x")
    out["ingest"] = ingest()
    print(f"ingest per transition: fetch from object store {out['ingest']['fetch_us']:.2f} us, "
          f"merge into buffer {out['ingest']['merge_us']:.2f} us  (target merge <= 2 us)")
    out["broadcast_ms"] = {n: broadcast(n) for n in (2, 4, 8)}
    print("broadcast of the [256, 256] Q-net (ray.put once, same ref to all, set_weights acked): " +
          ", ".join(f"{n} actors {ms:.1f} ms" for n, ms in out["broadcast_ms"].items()) +
          f"  (8 vs 2: {out['broadcast_ms'][8] / out['broadcast_ms'][2]:.2f}x)")
    out["staleness"] = staleness()
    s = out["staleness"]
    print(f"staleness, online CartPole, 2 actors, sync every {s['sync_every']} updates, chunk {s['grow_chunk']}: "
          f"mean {s['explorer/weights_lag_mean']:.1f}, p95 {s['explorer/weights_lag_p95']:.0f}, "
          f"max {s['explorer/weights_lag_max']:.0f} updates behind the learner")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    if started:
        ray.shutdown()


if __name__ == "__main__":
    main()
