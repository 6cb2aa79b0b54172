"""Where a CartPole policy fails, and whether its training data ever showed that failure.

    python benchmarks/cartpole_failures.py results/heldout/CartPole-v1/rrt-seed2 [RUN_DIR ...] [--arm ARM] [--json]

For each run folder: its saved policy (the validation-selected snapshot) plays the run's own test seeds in
Gymnasium's CartPole-v1, and each episode that terminates is listed by its step and its cause (the cart left the
track, |x| > 2.4, or the pole fell, |theta| > 0.2095). Beside it, the run's saved training buffer: how many of
its transitions terminate by each cause, and how many of its states hold the pole upright and still
(|theta| < 0.05, |theta'| < 0.5) with the cart far out (|x| > 1.5), the states a drifting balanced policy reaches
late in an episode. docs/learning.md item 17 reads these figures.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.evaluation.policy import load_policy, run_config

X_LIMIT = 2.4  # CartPole-v1's track ends; any other termination is the pole's (|theta| > 0.2095)


def failing_episodes(run_dir: Path, arm: str) -> dict:
    cfg = run_config(run_dir)
    policy = load_policy(run_dir, arm)
    env = gym.make("CartPole-v1")
    seeds = Evaluator(env_cfg=cfg.env, eval_cfg=cfg.eval, activation=cfg.network.activation).seeds  # the run's own
    failures = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        policy.reset()
        for step in range(1, 10_000):
            obs, _, terminated, truncated, _ = env.step(int(np.argmax(policy.q_values(obs))))
            if terminated:
                failures.append({"step": step, "cause": "track" if abs(obs[0]) > X_LIMIT else "pole"})
            if terminated or truncated:
                break
    return {"episodes": len(seeds), "failures": failures}


def buffer_figures(run_dir: Path, arm: str) -> dict:
    data = np.load(run_dir / "buffers" / f"{arm}.npz")
    obs, nxt, term = data["obs"], data["next_obs"], data["terminated"].astype(bool)
    track = term & (np.abs(nxt[:, 0]) > X_LIMIT)
    upright_far = (np.abs(obs[:, 2]) < 0.05) & (np.abs(obs[:, 3]) < 0.5) & (np.abs(obs[:, 0]) > 1.5)
    return {"transitions": int(len(obs)), "terminated_by_track": int(track.sum()),
            "terminated_by_pole": int((term & ~track).sum()), "upright_far_out": int(upright_far.sum())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dirs", nargs="+", type=Path)
    ap.add_argument("--arm", help="the arm whose policy and buffer to read (default: the run's first arm)")
    ap.add_argument("--json", action="store_true", help="one JSON object per run instead of a line")
    args = ap.parse_args(argv)
    for run_dir in args.run_dirs:
        env_id = run_config(run_dir).env.id
        if env_id != "CartPole-v1":
            print(f"RUN_DIR={str(run_dir)!r}: env.id={env_id!r}; this diagnostic reads CartPole-v1 runs only",
                  file=sys.stderr)
            return 2
        summary = json.loads((run_dir / "summary.json").read_text())
        arm = args.arm or next(iter(summary["arms"]))
        out = {"run": str(run_dir), "arm": arm, **failing_episodes(run_dir, arm), "buffer": buffer_figures(run_dir, arm)}
        if args.json:
            print(json.dumps(out))
            continue
        f, b = out["failures"], out["buffer"]
        steps = sorted(x["step"] for x in f)
        print(f"{run_dir} ({arm}): {len(f)} of {out['episodes']} test episodes fail "
              f"({sum(x['cause'] == 'track' for x in f)} off the track, {sum(x['cause'] == 'pole' for x in f)} by the "
              f"pole; steps {steps[0] if steps else '-'}..{steps[-1] if steps else '-'}); buffer: {b['transitions']} "
              f"transitions, {b['terminated_by_track']} end off the track, {b['terminated_by_pole']} by the pole, "
              f"{b['upright_far_out']} upright and still with |x| > 1.5")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
