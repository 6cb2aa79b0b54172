"""Our nearest-node index (tree.search = kdtree) against well-kept ANN libraries, on a real forest, 1 thread.

The points are the search points of a MountainCar forest grown to --nodes with the paper's metric (softmax-Q
cosine: unit vectors in 3-D, clustered) and only its valid nodes; the targets are the explorer's own random
targets. Per index: the build time (per point: what each new node costs to insert), the time of one query
(one target per call, as Algorithm 1 asks), and recall: the share of queries whose answer is as near as the
exact nearest (ours is exact, so 1 by construction; checked against the float64 distance here). Peers:
hnswlib and faiss HNSW at three efSearch values, faiss's exact flat scan. All in one run, so the machine's
drift hits every row alike; the last column is each query time over ours.

    .venv/bin/pip install -e ".[peers]"   # hnswlib, faiss-cpu: only this script needs them
    .venv/bin/python benchmarks/index_peers.py [--nodes 1000000] [--queries 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rrt_ray.config import Config
from rrt_ray.envs import make_env
from rrt_ray.explorer import Explorer
from rrt_ray.learner import QNetwork


def timed_queries(query, targets: np.ndarray) -> tuple[float, np.ndarray]:
    """(µs per query, answers) after a short warm-up (first calls compile or page in)."""
    for t in targets[:20]:
        query(t)
    start = time.perf_counter()
    got = np.array([query(t) for t in targets])
    return (time.perf_counter() - start) / len(targets) * 1e6, got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodes", type=int, default=1_000_000)
    ap.add_argument("--queries", type=int, default=2000)
    args = ap.parse_args()
    try:
        import faiss
        import hnswlib
    except ImportError as e:
        raise SystemExit(f"index_peers.py needs the peers: pip install -e '.[peers]' (hnswlib, faiss-cpu): {e}")
    torch.set_num_threads(1)
    faiss.omp_set_num_threads(1)

    cfg = Config(env={"id": "MountainCar-v0"}, tree={"n_samples": args.nodes, "rollout_batch": 64, "search": "kdtree"})
    env = make_env(cfg.env)
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=0,
                  weights=QNetwork(env.obs_dim, env.n_actions, [256, 256]).get_weights())
    ex.grow(args.nodes)
    forest, index = ex.forest, ex.forest.index
    valid = np.flatnonzero(forest.valid_mask())
    points = forest.key[valid, :-1].astype(np.float64)
    points /= np.linalg.norm(points, axis=1, keepdims=True)
    ex._refill_targets()
    targets = np.resize(ex._targets.astype(np.float64), (args.queries, points.shape[1]))
    targets /= np.linalg.norm(targets, axis=1, keepdims=True)
    print(f"# MountainCar forest of {forest.n_nodes:,} nodes, {len(points):,} valid (the indexed points), "
          f"{len(targets):,} queries, 1 thread")

    index.reset()
    start = time.perf_counter()
    index.update(forest)
    build = time.perf_counter() - start
    q_ours, ours = timed_queries(lambda t: index.ties(forest, t)[0], targets)
    exact_d2 = ((points[np.searchsorted(valid, ours)] - targets) ** 2).sum(1)

    def recall(rows: np.ndarray) -> float:
        d2 = ((points[rows] - targets) ** 2).sum(1)
        return float(np.mean(d2 <= exact_d2 * (1 + 1e-6) + 1e-15))

    print("| index | build s (µs per point) | query µs | recall | query time / ours |")
    print("|---|---|---|---|---|")
    print(f"| ours: compiled k-d tree, exact float64 | {build:.2f} ({build / len(points) * 1e6:.2f}) | {q_ours:.1f} | 1.000 | 1.00 |")
    f32 = points.astype(np.float32)
    hnsw = hnswlib.Index(space="l2", dim=points.shape[1])
    hnsw.init_index(max_elements=len(points), M=16, ef_construction=100)
    hnsw.set_num_threads(1)
    start = time.perf_counter()
    hnsw.add_items(f32, np.arange(len(points)))
    b = time.perf_counter() - start
    for ef in (16, 64, 256):
        hnsw.set_ef(ef)
        q, got = timed_queries(lambda t: hnsw.knn_query(t[None].astype(np.float32), k=1)[0][0, 0], targets)
        print(f"| hnswlib HNSW M=16, ef_construction=100, ef={ef} | {b:.2f} ({b / len(points) * 1e6:.1f}) | {q:.1f} | "
              f"{recall(got):.3f} | {q / q_ours:.2f} |")
    fh = faiss.IndexHNSWFlat(points.shape[1], 16)
    fh.hnsw.efConstruction = 100
    start = time.perf_counter()
    fh.add(f32)
    b = time.perf_counter() - start
    for ef in (16, 64, 256):
        fh.hnsw.efSearch = ef
        q, got = timed_queries(lambda t: fh.search(t[None].astype(np.float32), 1)[1][0, 0], targets)
        print(f"| faiss IndexHNSWFlat M=16, efConstruction=100, efSearch={ef} | {b:.2f} ({b / len(points) * 1e6:.1f}) | "
              f"{q:.1f} | {recall(got):.3f} | {q / q_ours:.2f} |")
    flat = faiss.IndexFlatL2(points.shape[1])
    flat.add(f32)
    few = targets[:200]
    q, got = timed_queries(lambda t: flat.search(t[None].astype(np.float32), 1)[1][0, 0], few)
    d2 = ((points[got] - few) ** 2).sum(1)
    print(f"| faiss IndexFlatL2 (exact scan, float32; 200 queries) | - | {q:.1f} | "
          f"{np.mean(d2 <= exact_d2[:200] * (1 + 1e-6) + 1e-15):.3f} | {q / q_ours:.2f} |")
    print("# none of the peers filters exhausted nodes or excludes the rollouts in progress: the forest's search "
          "would have to delete them (HNSW marks deletions and still walks them) or over-fetch and filter")


if __name__ == "__main__":
    main()
