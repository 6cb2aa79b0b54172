"""Tree growth speed vs the floor measured in the same run, up to forests of a million nodes.

floor = one set-state + step of the env, plus one [256, 256] Q forward (numpy, batch 1) per sample:
the work any implementation of Algorithm 1 must do. Per (env, search, rollout_batch, N) we print
samples/s, the ratio to the floor, per-sample cost at N vs at the first N (a quadratic term would
show here; also over each size's own floor, so the machine's drift cancels), the speed vs the first
rollout_batch (1) at the same N, measured right before it, bytes per node (the node arrays plus the
search index), and the growth of the process's resident memory per node (explorer built and grown).
Sizes under 100,000 are grown several times (seeds 0, 1, ...) and the median time is kept. rollout_batch > 1 is the
lockstep path: the envs' batched dynamics (`step_many`), one Q forward and one insert per step.

`--searches exact kdtree` grows with the exact scan and with the k-d tree index (tree.search); the
exact scan is skipped above `--exact-max` (its cost is O(N) per search). For the last kdtree forest
of each env we print the recall against the exact scan (the scan's tie set, float32 as configured;
and the float64 nearest) and the time of a weight sync (re-embedding every node + rebuilding the index).

With kdtree, the largest forest of each rollout_batch then grows `--chunk` more samples per round, in
`--rounds` rounds alternating with fresh forests of the smallest size (exact and kdtree): the marginal
per-sample cost at N against that at the small N, both measured within the same minute or two.

    .venv/bin/python benchmarks/tree_growth.py [--sizes 2000 8000 50000] [--envs MountainCar-v0 Acrobot-v1]
        [--batches 1 16] [--searches exact] [--exact-max 50000] [--rounds 5] [--chunk 20000]
"""

from __future__ import annotations

import argparse
import platform
import resource
import time

import numpy as np
import torch

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.explorer import Explorer
from rrt_ray.learner import NumpyQ, QNetwork
from rrt_ray.learner.threads import blas_pinned
from rrt_ray.tree import guidance


def floor_us(env, q: NumpyQ, n: int = 3000, repeats: int = 3) -> float:
    """µs per sample of the floor, median of `repeats` timings."""
    times = []
    for _ in range(repeats):
        rng = np.random.default_rng(0)
        state, _ = env.reset(0)
        elapsed = 0
        t = time.perf_counter()
        with blas_pinned():
            for _ in range(n):
                res = env.step_from(state, elapsed, int(rng.integers(env.n_actions)))
                q(res.obs[None])
                state, elapsed = (res.state, elapsed + 1) if not (res.terminated or res.truncated) else (env.reset(0)[0], 0)
        times.append((time.perf_counter() - t) / n * 1e6)
    return float(np.median(times))


def rss() -> int:
    """Resident bytes of this process now (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def grow(env_id: str, n: int, batch: int, search: str, weights):
    """The last explorer grown, its µs per sample (median over repeats: a small forest grows in milliseconds,
    so one growth would be mostly noise), bytes per node, RSS growth per node."""
    cfg = Config(env={"id": env_id}, tree={"n_samples": n, "rollout_batch": batch, "search": search})
    pers = []
    for seed in range(max(1, min(9, 100_000 // n))):
        rss0 = rss()
        ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=seed, weights=weights)
        t = time.perf_counter()
        ex.grow(n)
        pers.append((time.perf_counter() - t) / n * 1e6)
        grown = rss() - rss0
    return ex, float(np.median(pers)), ex.forest.nbytes() / ex.forest.n_nodes, grown / ex.forest.n_nodes


def recall(ex: Explorer, n_targets: int = 300) -> tuple[float, float]:
    """Share of searches whose pick is in the exact (float32) scan's tie set; share that is the float64 nearest
    (within 1e-12: equal features scored in different orders)."""
    f = ex.forest
    ex._refill_targets()
    valid = f.valid_mask()
    feats = f.key[: f.n_nodes, :-1].astype(np.float64)
    scan_hits = f64_hits = 0
    targets = ex._targets[:n_targets]
    for t in targets:
        scores = f.scores(t)
        pick = f.index.ties(f, t)[0]
        scan_hits += scores[pick] == scores.max()
        t64 = t.astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            m = guidance.cosine(feats, t64[None]) if f.metric == "cosine_softmax_q" else -((feats - t64) ** 2).sum(1)
        m[~valid] = -np.inf
        f64_hits += m[pick] >= m.max() - 1e-12 * (1 + abs(m.max()))
    return scan_hits / len(targets), f64_hits / len(targets)


def reembed_s(ex: Explorer, obs_dim: int, n_actions: int) -> tuple[float, float]:
    """(seconds of set_weights: one forward over every node + re-keying, seconds of the first search after it:
    the index rebuild)."""
    weights = QNetwork(obs_dim, n_actions, [256, 256]).get_weights()
    t = time.perf_counter()
    ex.set_weights(ex.version + 1, weights)
    forward = time.perf_counter() - t
    ex._refill_targets()
    t = time.perf_counter()
    ex.forest.nearest_many(ex._targets[:1], ex.rng)
    return forward, time.perf_counter() - t


def alternating(env_id: str, big: Explorer, small_n: int, batch: int, weights, rounds: int, chunk: int):
    """The marginal µs per sample of the big forest (growing `chunk` more), and the µs per sample of fresh
    small forests with the exact scan and with the index, in alternating rounds: medians over the rounds,
    so a drift of the machine's speed hits both sides alike."""
    at_big, small = [], {"exact": [], "kdtree": []}
    for _ in range(rounds):
        for search in small:
            small[search].append(grow(env_id, small_n, batch, search, weights)[1])
        t = time.perf_counter()
        big.grow(chunk)
        at_big.append((time.perf_counter() - t) / chunk * 1e6)
    return float(np.median(at_big)), {k: float(np.median(v)) for k, v in small.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 8000, 50000])
    ap.add_argument("--envs", nargs="+", default=["MountainCar-v0", "Acrobot-v1"])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 16], help="tree.rollout_batch values (1 = exact Algorithm 1)")
    ap.add_argument("--searches", nargs="+", default=["exact"], choices=["exact", "kdtree"])
    ap.add_argument("--exact-max", type=int, default=50_000, help="largest N grown with the exact scan")
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds: the largest kdtree forest's marginal "
                    "cost vs fresh forests of the smallest size (0: skip)")
    ap.add_argument("--chunk", type=int, default=20_000, help="samples the large forest grows per round")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"# tree growth, 1 thread, {platform.processor() or platform.machine()}, python {platform.python_version()}; "
          f"tree.metric cosine_softmax_q, random [256, 256] guide, K = 5")
    print("| env | search | rollout_batch | N | samples/s | floor samples/s | time / floor | cost per sample vs N=first "
          "| the same, each over its own floor | speed vs the first rollout_batch | bytes/node (arrays + index) "
          "| RSS growth / node |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    notes, marginal = [], []
    for env_id in args.envs:
        env = make_env(Config(env={"id": env_id}).env)
        weights = QNetwork(env.obs_dim, env.n_actions, [256, 256]).get_weights()
        q = NumpyQ(weights)
        for search in args.searches:
            sizes = [n for n in args.sizes if search != "exact" or n <= args.exact_max]
            first: dict[int, float] = {}
            last = None
            for n in sizes:  # every rollout_batch at one N back to back: their ratio sees the same load
                floor = floor_us(env, q)  # re-measured beside each size: noise on a shared machine cancels
                base = None
                for batch in args.batches:
                    ex, per, nbytes, rss_node = grow(env_id, n, batch, search, weights)
                    first.setdefault(batch, (per, floor))
                    base = base or per
                    # over its own floor: the machine's speed, which moves ~2x over minutes here, cancels
                    normed = (per / floor) / (first[batch][0] / first[batch][1])
                    print(f"| {env_id} | {search} | {batch} | {n:,} | {1e6 / per:,.0f} | {1e6 / floor:,.0f} | "
                          f"{per / floor:.2f} | {per / first[batch][0]:.2f} | {normed:.2f} | {base / per:.2f} | "
                          f"{nbytes:.0f} | {rss_node:.0f} |", flush=True)
                    if search == "kdtree" and n == sizes[-1] and batch == args.batches[-1]:
                        last = ex
                    if search == "kdtree" and n == sizes[-1] and args.rounds and len(sizes) > 1:
                        big, small = alternating(env_id, ex, sizes[0], batch, weights, args.rounds, args.chunk)
                        marginal.append((env_id, batch, ex.forest.n_nodes, big, small))
                    del ex
            if last is not None:
                r_scan, r64 = recall(last)
                fwd, rebuild = reembed_s(last, env.obs_dim, env.n_actions)
                tree = last.forest.index.stats()
                notes.append(f"{env_id} kdtree, N={last.forest.n_nodes:,}: recall vs the exact float32 scan {r_scan:.3f}, "
                             f"float64-nearest {r64:.3f}; tree nodes {tree['nodes']:,}, depth {tree['depth']}, points held "
                             f"{tree['points']:,} (invalid ones removed by searches since the rebuild: {tree['removed']:,}); "
                             f"weight sync: re-embed {fwd:.2f} s + index rebuild {rebuild:.2f} s")
                del last
    for line in notes:
        print("#", line)
    if marginal:
        print(f"\n# marginal cost at the largest N (kdtree, {args.chunk:,} more samples per round) vs fresh forests of "
              f"N = {args.sizes[0]:,}, {args.rounds} alternating rounds, medians")
        print("| env | rollout_batch | N at the end | µs/sample at N | µs/sample at small N, exact | "
              "the same, kdtree | cost at N / small exact | cost at N / small kdtree |")
        print("|---|---|---|---|---|---|---|---|")
        for env_id, batch, n, big, small in marginal:
            print(f"| {env_id} | {batch} | {n:,} | {big:.1f} | {small['exact']:.1f} | {small['kdtree']:.1f} | "
                  f"{big / small['exact']:.2f} | {big / small['kdtree']:.2f} |", flush=True)


if __name__ == "__main__":
    main()
