"""What the forest alone knows, before any network: graph values, the greedy policy of them, and the truth.

    python benchmarks/graph_diagnostics.py examples/rooms.yaml [--set tree.n_samples=4000 ...] [--exact-bfs]

Grows the rrt arm's forest as the paper protocol does (benchmarks/tree_diagnostics.py), merges it into a
graph (rrt_ray/learner/graph_values.py, at learner.graph_resolution: exact vertices by default), runs value
iteration with pessimistic fill, and scores the greedy policy of those values with the one evaluator (test
seeds, standard rewards), with no network: an observation that borrows no vertex within eval.forest_radius takes
action 0. The episode memory (eval.forest_memory) is on unless --no-memory. With --exact-bfs (discrete,
deterministic envs with few states) it also enumerates the env's true reachable graph from the forest's roots
and the test starts, and compares the forest's values with the true optimal values on the forest's vertices.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rrt_ray.arms.context import Context
from rrt_ray.config import load_config
from rrt_ray.envs import make_env
from rrt_ray.learner.forest_policy import ForestQ
from rrt_ray.learner.graph_values import ForestGraph, pool_resolution

from tree_diagnostics import grow_forest  # noqa: E402  (run from benchmarks/ or with it on sys.path)


def lower_bound(ctx, data, gamma) -> float:
    lo = ctx.q_bounds[0] if ctx.q_bounds else min(0.0, float(data.reward.min())) / (1 - gamma)
    return float(lo)


def true_values(env, starts, gamma, limit=200_000):
    """BFS over the exact reachable graph of a deterministic env (time limit ignored), then value iteration."""
    key = lambda s: np.asarray(s, np.float64).tobytes()
    index, states, frontier = {}, [], []
    for s in starts:
        if key(s) not in index:
            index[key(s)] = len(states)
            states.append(s)
            frontier.append(s)
    edges = []
    while frontier and len(states) < limit:
        s = frontier.pop()
        for a in range(env.n_actions):
            r = env.step_from(s, 0, a)
            k = key(r.state)
            if k not in index:
                index[k] = len(states)
                states.append(r.state)
                if not r.terminated:
                    frontier.append(r.state)
            edges.append((index[key(s)], a, r.reward, index[k], r.terminated))
    src, act, rew, dst, term = (np.array(c) for c in zip(*edges))
    v = np.zeros(len(states))
    for _ in range(100_000):
        q = np.full((len(states), env.n_actions), -np.inf)
        q[src, act] = rew + gamma * (~term.astype(bool)) * v[dst]
        nv = np.where(np.isfinite(q.max(1)), q.max(1), 0.0)
        if np.abs(nv - v).max() < 1e-10:
            break
        v = nv
    return index, v, np.array(states)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--resolution", type=float, default=None, help="merge cell; default: learner.graph_resolution")
    ap.add_argument("--radius", type=float, default=None, help="nearest-vertex radius; default: eval.forest_radius")
    ap.add_argument("--no-memory", action="store_true", help="the stateless forest policy (no episode memory)")
    ap.add_argument("--exact-bfs", action="store_true")
    args = ap.parse_args()
    cfg = load_config(args.config, args.overrides)
    ctx = Context(cfg, recorder=None, progress=False)
    ex, data, grow_s = grow_forest(cfg)
    gamma = cfg.learner.gamma
    t0 = time.perf_counter()
    graph = ForestGraph(data, ctx.n_actions, gamma,
                        resolution=cfg.learner.graph_resolution if args.resolution is None else args.resolution)
    low = lower_bound(ctx, data, gamma)
    backup = graph.backup(fill=low)
    vi_s = time.perf_counter() - t0
    radius = args.radius if args.radius is not None else cfg.eval.forest_radius
    radius = (graph.resolution or pool_resolution(data, None)) if radius is None else radius
    policy = ForestQ(graph, backup.q, network=None, floor=low, radius=radius,
                     memory=cfg.eval.forest_memory and not args.no_memory)
    scores = ctx.evaluator.score(policy)
    out = {"config": args.config, "set": args.overrides, "transitions": len(data), "vertices": graph.n_vertices,
           "resolution": graph.resolution, "radius": radius, "memory": policy.gamma is not None, "sweeps": backup.sweeps, "converged": backup.converged,
           "graph_s": round(vi_s, 3), "grow_s": round(grow_s, 2),
           "terminated_transitions": int(data.terminated.sum()),
           "forest_policy/return_mean": round(scores["eval/return_mean"], 2),
           "forest_policy/return_std": round(scores["eval/return_std"], 2),
           "forest_policy/vertex_hit_rate": round(policy.hits / max(policy.queries, 1), 4)}
    if "eval/success_rate" in scores:
        out["forest_policy/success_rate"] = scores["eval/success_rate"]
    if args.exact_bfs:
        env = make_env(cfg.env)
        starts = [env.reset(s)[0] for s in range(cfg.eval.seed_base, cfg.eval.seed_base + cfg.eval.episodes)]
        starts += [ex.forest.state[i] for i in range(ex.forest.n_nodes)]
        index, v_true, states = true_values(env, starts, gamma)
        obs_true = env.observe_many(states)
        vert = graph.vertex_of(obs_true)
        seen = vert >= 0
        err = backup.v[vert[seen]] - v_true[seen]
        expanded = graph.tried.any(axis=1)[vert[seen]]
        out.update({"true_states": len(states), "forest_covers_share": round(float(seen.mean()), 4),
                    "value_abs_err_expanded_max": round(float(np.abs(err[expanded]).max()), 6) if expanded.any() else None,
                    "value_exact_share_expanded": round(float((np.abs(err[expanded]) < 1e-6).mean()), 4) if expanded.any() else None,
                    "value_never_above_truth": bool((err <= 1e-6).all())})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
