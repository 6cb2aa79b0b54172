"""What tree.inert_try_rate buys a forest: layouts, distinct states and goal transitions for the same env steps.

Grows best/default's forest (no guide, expand all, revisits skip, the budget's roots) for one env and budget at
each rate and each tree.inert_actions rule, in this one process, and prints a row per pair with the ratio to
rate 1 (every untried action stepped). The rate applies to the actions the adapter declares inert (declared:
FourRooms' pickup, drop, toggle and done; DoorKey's done) or to those that never moved a state in this forest
(learnt); on the paper envs every action moves the state and the rows are equal.

    python benchmarks/inert_actions.py --env MiniGrid-FourRooms-v0 --steps 100000 --rates 1 0.125 0
    python benchmarks/inert_actions.py --env MiniGrid-DoorKey-8x8-v0 --rates 1 0.125 --inert-actions declared learnt
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rrt_ray.config import load_config
from rrt_ray.explorer import Explorer


def grow(env_id: str, steps: int, rate: float, rule: str, seed: int) -> dict:
    cfg = load_config("best/default", {"env.id": env_id, "run.env_steps": steps, "tree.inert_try_rate": rate,
                                       "tree.inert_actions": rule})
    t = time.perf_counter()
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=seed, weights=None)
    ex.grow(cfg.tree.n_samples)
    f, n = ex.forest, ex.forest.n_nodes
    kids = f.parent[:n] >= 0
    same = (f.state[:n][kids] == f.state[f.parent[:n][kids]]).all(axis=1)
    stats = ex.stats()
    return {"rate": rate, "rule": rule, "layouts": len(ex.reset_seeds), "distinct": int(stats["tree/distinct_states"]),
            "goal": int(stats["tree/goal_transitions"]), "self_loops": float(same.mean()),
            "steps": ex.env_steps, "s": time.perf_counter() - t}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="MiniGrid-FourRooms-v0")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--rates", nargs="+", type=float, default=[1.0, 0.125, 0.0])
    p.add_argument("--inert-actions", nargs="+", default=["declared"], choices=["declared", "learnt"])
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    rows = [grow(args.env, args.steps, r, rule, args.seed) for rule in args.inert_actions for r in args.rates]
    base = next((r for r in rows if r["rate"] == 1.0), rows[0])
    print(f"{args.env}, {args.steps:,} env steps, seed {args.seed} (ratios against rate {base['rate']:g})")
    print("| tree.inert_actions | tree.inert_try_rate | env steps | layouts (roots) | distinct states | goal transitions | children equal to their parent | s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['rule']} | {r['rate']:g} | {r['steps']:,} | {r['layouts']} ({r['layouts'] / base['layouts']:.2f}x) | "
              f"{r['distinct']:,} ({r['distinct'] / base['distinct']:.2f}x) | {r['goal']} ({r['goal'] / max(base['goal'], 1):.2f}x) | "
              f"{r['self_loops']:.0%} | {r['s']:.1f} |")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
