"""Does a forest with no guide reach the goal on the sparse suite, how soon, and what does it cover?

    python benchmarks/sparse_diagnostics.py [--env ID ...] [--seeds 0 1 2] [--budget N] [--set KEY=VALUE ...]

Grows the rrt arm's forest alone (tree.metric euclidean_state, tree.expand all, tree.rollout_k 5, no guide,
unless --set says otherwise) to --budget env steps and prints one JSON line per env and seed:
  first_goal_step  env steps (transitions, roots not counted) up to and including the first goal transition
  goal_transitions goal transitions in the forest at the end
  coverage         grid envs: share of the roots' free cells (walls excluded, door and goal included) with a
                   node on them; SparsePointMaze: share of a 50x50 grid of the unit square's cells
  distinct_states  distinct hidden states among the nodes
  reachable_states hidden states reachable from the roots (BFS over the env's batched step, no time limit;
                   goal states counted, not expanded): distinct_states / reachable_states is the forest's share
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from rrt_ray.config import build_config
from rrt_ray.explorer import Explorer

DEFAULT_ENVS = ["SparsePointMaze-v0", "SparseKeyDoor-v0", "MiniGrid-DoorKey-5x5-v0", "MiniGrid-DoorKey-8x8-v0",
                "MiniGrid-FourRooms-v0"]
TREE = {"guide.pool_size": 0, "tree.metric": "euclidean_state", "tree.expand": "all", "tree.rollout_k": 5}


def coverage(env, env_id: str, states: np.ndarray) -> float:
    if env_id == "SparsePointMaze-v0":
        cells = np.clip((states[:, :2] * 50).astype(np.int64), 0, 49)
        return len(np.unique(cells[:, 0] * 50 + cells[:, 1])) / 2500
    if env_id == "SparseKeyDoor-v0":
        from rrt_ray.envs.sparse import KD_WALL

        return len({(int(r), int(c)) for r, c in states[:, :2]}) / int((~KD_WALL).sum())
    free = seen = 0
    for seed in np.unique(states[:, 0]).tolist():
        lay = env.layout(int(seed))
        own = states[states[:, 0] == seed]
        free += int((~lay.wall).sum())
        seen += len({(int(x), int(y)) for x, y in own[:, 1:3]})
    return seen / free


def reachable(env, roots: np.ndarray) -> int:
    """How many hidden states the roots reach (BFS, every action, through `step_many`)."""
    seen = {r.tobytes() for r in roots}
    frontier = roots
    acts = np.arange(env.n_actions)
    while len(frontier):
        res = env.step_many(np.repeat(frontier, len(acts), axis=0), np.zeros(len(frontier) * len(acts), np.int64),
                            np.tile(acts, len(frontier)))
        fresh = []
        for row, term in zip(res.state, res.terminated):
            if row.tobytes() not in seen:
                seen.add(row.tobytes())
                if not term:
                    fresh.append(row)
        frontier = np.stack(fresh) if fresh else frontier[:0]
    return len(seen)


def diagnose(env_id: str, seed: int, budget: int, overrides: dict) -> dict:
    cfg = build_config({}, {**TREE, "env.id": env_id, "tree.n_samples": budget, "run.seed": seed, **overrides})
    ex = Explorer(env_cfg=cfg.env, tree_cfg=cfg.tree, seed=np.random.SeedSequence(seed), weights=None,
                  reset_seed_limit=cfg.eval.seed_base, goal_on_termination=True)
    t0 = time.perf_counter()
    ex.grow(budget)
    wall = time.perf_counter() - t0
    f = ex.forest
    n = f.n_nodes
    steps = np.cumsum(f.parent[:n] >= 0)  # transitions made up to each node
    goals = np.flatnonzero(f.terminated[:n])
    return {"env": env_id, "seed": seed, "env_steps": budget, "roots": int(f.n_roots),
            "first_goal_step": int(steps[goals[0]]) if len(goals) else None,
            "goal_transitions": int(len(goals)), "coverage": round(coverage(ex.env, env_id, f.state[:n]), 4),
            "distinct_states": int(f.distinct_states()),
            "reachable_states": reachable(ex.env, f.state[:n][f.parent[:n] < 0]), "grow_s": round(wall, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", nargs="+", default=DEFAULT_ENVS)
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--budget", type=int, default=20_000)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    overrides = dict(kv.split("=", 1) for kv in args.overrides)
    overrides = {k: json.loads(v) if v[:1].isdigit() or v[:1] in "[{" else v for k, v in overrides.items()}
    for env_id in args.env:
        for seed in args.seeds:
            print(json.dumps(diagnose(env_id, seed, args.budget, overrides)), flush=True)


if __name__ == "__main__":
    main()
