"""Cheap measurements of a forest before any learning sweep: does the search collapse, what does it cover?

    python benchmarks/tree_diagnostics.py configs/cartpole_quick.yaml [--set tree.search=kdtree ...]

Grows the rrt arm's forest exactly as the paper protocol does (the guide first, when the metric needs
one and guide.pool_size > 0) and prints: the share of nearest searches that ended in a tie and the
mean tie size, max depth, branching, coverage of the report's fixed 40x40 state grid, goal
transitions, and the share of expanded states whose every action the buffer holds.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rrt_ray.config import load_config
from rrt_ray.explorer import Explorer
from rrt_ray.arms.context import Context
from rrt_ray.arms.protocol import collect, train_offline
from rrt_ray.report.common import STATE_PLANES
from rrt_ray.report.tables import coverage, grid_counts


def grow_forest(cfg):
    ctx = Context(cfg, recorder=None, progress=False)
    weights = None
    if cfg.guide.pool_size > 0 and not (cfg.tree.metric == "euclidean_state" and cfg.guide.pool_size == 0):
        pool, _ = collect(ctx, "random", ctx.seeds.guide_pool, cfg.guide.pool_size, "pool")
        guide = ctx.new_learner()
        train_offline(ctx, "rrt", "guide", guide, pool, cfg.guide.updates or cfg.learner.updates, len(pool))
        weights = guide.get_weights()[1]
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=ctx.seeds.tree.spawn(1)[0], weights=weights,
                  reset_seed_limit=cfg.eval.seed_base, activation=cfg.network.activation,
                  goal_on_termination=ctx.spec.goal_on_termination)
    t0 = time.perf_counter()
    data = ex.grow(cfg.tree.n_samples)
    return ex, data, time.perf_counter() - t0


def diagnose(cfg) -> dict:
    ex, data, wall = grow_forest(cfg)
    f = ex.forest
    n = f.n_nodes
    s = ex.stats()
    out = {k.split("/")[1]: round(v, 4) for k, v in s.items() if k in (
        "tree/tied_search_ratio", "tree/tie_size_mean", "tree/depth_max", "tree/branching_mean",
        "tree/goal_transitions", "tree/distinct_states", "tree/extra_roots")}
    plane = STATE_PLANES.get(cfg.env.id)
    if plane is not None:
        counts, _ = grid_counts(*plane.project(data.obs), plane.x_range, plane.y_range)
        out["coverage_40x40"] = round(coverage(counts), 4)
    children = f.tried[:n].sum(1)
    expanded = children > 0
    out["all_actions_share"] = round(float((children[expanded] == f.n_actions).mean()), 4) if expanded.any() else 0.0
    probs = f.probs[:n]
    out["rollout_maxprob_gt_0.99"] = round(float((probs.max(1) > 0.99).mean()), 4)
    out["state_abs_max"] = np.abs(f.state[:n]).max(0).round(3).tolist()
    out["grow_s"] = round(wall, 2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    cfg = load_config(args.config, args.overrides)
    print(json.dumps({"config": args.config, "set": args.overrides, **diagnose(cfg)}))


if __name__ == "__main__":
    main()
