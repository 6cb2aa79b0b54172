"""What can the learner do with perfect coverage? A diagnostic for "is it the data or the learner?"

    python benchmarks/ideal_pool.py configs/best/mountaincar.yaml [--states 16667] [--set learner.updates=6000 ...]

Builds an *ideal* fixed pool: `--states` hidden states drawn uniformly inside the env's state bounds
(the tree's random-target distribution), every action of each, stepped with the env's own
`step_from` (Gymnasium's dynamics; standard rewards). Trains the config's offline learner on it exactly as
the rrt arm trains on its forest (`arms.protocol.train_offline`: same minibatches, same evaluator) and
prints the evaluation curve. If this curve is no better than the forest's, the forest is not the limit.
The pool's env steps are not a budget anyone could spend: the states are drawn, not reached.
"""

from __future__ import annotations

import argparse

import numpy as np

from rrt_ray.arms.context import Context
from rrt_ray.arms.protocol import train_offline
from rrt_ray.config import load_config
from rrt_ray.envs import make_env
from rrt_ray.types import Transitions


def ideal_pool(env, n_states: int, rng: np.random.Generator) -> Transitions:
    states = env.sample_states(n_states, rng)
    rows = []
    for s in states:
        obs = env.observe(s)
        for a in range(env.n_actions):
            res = env.step_from(s, 0, a)
            rows.append((obs, a, res.reward, res.obs, res.terminated))
    n = len(rows)
    return Transitions(
        obs=np.stack([r[0] for r in rows]).astype(np.float32), action=np.array([r[1] for r in rows], np.int64),
        reward=np.array([r[2] for r in rows], np.float32), next_obs=np.stack([r[3] for r in rows]).astype(np.float32),
        terminated=np.array([r[4] for r in rows], bool), truncated=np.zeros(n, bool),
        weights_version=np.zeros(n, np.int32), node=np.arange(1, n + 1, dtype=np.int64), parent=np.zeros(n, np.int64))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--states", type=int, default=16_667, help="states in the pool (each with every action)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    cfg = load_config(args.config, args.set + ["learner.target=td"])  # no forest: no tree returns
    ctx = Context(cfg, recorder=None, progress=False)
    pool = ideal_pool(make_env(cfg.env), args.states, np.random.default_rng(ctx.seeds.fixed_pool))
    print(f"{cfg.env.id}: ideal pool of {len(pool):,} transitions ({args.states:,} uniform states x every action), "
          f"{int(pool.terminated.sum())} terminal; learner: {cfg.learner.updates} updates, batch {cfg.learner.batch_size}, "
          f"input_norm {cfg.network.input_norm}")
    for row in train_offline(ctx, "ideal", "pool", ctx.new_learner(), pool, cfg.learner.updates, len(pool)):
        print(f"  updates {row['updates']:>6}  test {row['eval/return_mean']:8.1f} ± {row['eval/return_std']:5.1f}"
              f"  validation {row.get('eval/val_return_mean', float('nan')):8.1f}", flush=True)


if __name__ == "__main__":
    main()
