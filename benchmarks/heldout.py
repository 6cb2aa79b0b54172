"""Held-out seeds, one table: runs `rrt-ray run CONFIG` per (env, seed, arm) and tabulates the summaries.

    python benchmarks/heldout.py run --config best/default --env SparsePointMaze-v0:20000 --seeds 2 3 4 5 6 \
        --arms rrt dqn sb3_dqn --out results/heldout
    python benchmarks/heldout.py table results/heldout          # markdown: per seed and median, per env and arm
    python benchmarks/heldout.py forests results/heldout ...    # what each run's forest holds, and its policy's score

Each run is its own folder (OUT/<env>/<arm>-seed<k>), skipped when its summary.json exists, so an interrupted
batch continues where it stopped. The table reports the validation-selected snapshot's test mean (and success
rate where the env has one), the phase it came from (network `fresh`, or `forest`), and solves out of seeds.
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
from pathlib import Path


def run(args) -> None:
    for spec in args.env:
        env_id, steps = spec.rsplit(":", 1)
        for seed in args.seeds:
            for arm in args.arms:
                out = Path(args.out) / env_id / f"{arm}-seed{seed}"
                if (out / "summary.json").exists():
                    continue
                cmd = [sys.executable, "-m", "rrt_ray", "run", args.config, "--set", f"env.id={env_id}",
                       "--set", f"run.env_steps={steps}", "--set", f"run.arms=[{arm}]", "--set", f"run.seed={seed}",
                       "--set", "run.progress=false", *[a for s in args.set for a in ("--set", s)],
                       "--out", str(out), "--overwrite"]
                print(" ".join(cmd), flush=True)
                subprocess.run(cmd, stdout=subprocess.DEVNULL)


def to_threshold(run_dir: Path, arm: str, a: dict, threshold: float) -> tuple[float, int] | None:
    """(arm wall s, env steps) at the arm's first row whose validation mean reaches the threshold; None if none
    does. The rows' clock starts with their phase (an offline learner's after the forest is grown), so each is
    shifted by the arm's time before it (summaries written since carry the same figure as solve_wall_s)."""
    with open(run_dir / "evaluations.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["arm"] == arm]
    before = a["wall_s"] - max(float(r["wall_s"]) for r in rows)
    hit = next((r for r in rows if r.get("eval/val_return_mean") and float(r["eval/val_return_mean"]) >= threshold), None)
    return None if hit is None else (float(hit["wall_s"]) + before, int(float(hit["env_steps"])))


def _hit(hit: tuple[float, int] | None) -> str:
    return "—" if hit is None else f"{hit[0]:.0f} s, {hit[1]:,}"


def table(args) -> None:
    rows: dict[tuple[str, str], list[tuple[int, dict]]] = {}
    for path in sorted(Path(args.dir).glob("*/*/summary.json")):
        summary = json.loads(path.read_text())
        for arm, a in summary["arms"].items():
            hit = to_threshold(path.parent, arm, a, summary["solved_threshold"])
            rows.setdefault((summary["env"], arm), []).append((summary["seed"], a | {
                "threshold": summary["solved_threshold"], "to_threshold": hit}))
    print("| env | arm | seeds | selected test mean per seed | median | success rate per seed | solved | env steps | "
          "wall s (median) | to the threshold on validation: wall s / env steps per seed |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (env, arm), runs in sorted(rows.items()):
        runs.sort(key=lambda r: r[0])
        means = [a["selected_eval_mean"] for _, a in runs]
        phase = lambda a: "f" if str(a.get("selected_phase")).startswith("forest") else ""
        per_seed = " / ".join(f"{m:.1f}{phase(a)}" for m, (_, a) in zip(means, runs))
        success = [a.get("selected_success_rate") for _, a in runs]
        succ = " / ".join("—" if s is None else f"{s:.2f}" for s in success)
        solved = sum(m >= a["threshold"] for m, (_, a) in zip(means, runs))
        print(f"| {env} | {arm} | {', '.join(str(s) for s, _ in runs)} | {per_seed} | {statistics.median(means):.1f} | "
              f"{succ} | {solved}/{len(runs)} | {runs[0][1]['env_steps']:,} | "
              f"{statistics.median(a['wall_s'] for _, a in runs):.0f} | "
              f"{' / '.join(_hit(a['to_threshold']) for _, a in runs)} |")
    print("\n(f: the validation seeds picked the forest policy's snapshot)")


def forests(args) -> None:
    """What each run's forest holds (summary.json's tree/ figures) and what acting on it alone scores: the
    forest policy's last evaluation (graph values where the forest holds the state, the network elsewhere)."""
    print("| run | env | seed | goal transitions | distinct states | mean depth | forest policy, last (test mean) |")
    print("|---|---|---|---|---|---|---|")
    for d in args.dirs:
        for path in sorted(Path(d).glob("*/*/summary.json")):
            s = json.loads(path.read_text())
            for arm, a in s["arms"].items():
                tree = a.get("tree") or {}
                if not tree:
                    continue
                forest = a.get("forest_eval_return_mean")
                print(f"| {d} | {s['env']} | {s['seed']} | {tree.get('tree/goal_transitions', 0):,.0f} | "
                      f"{tree.get('tree/distinct_states', 0):,.0f} | {tree.get('tree/depth_mean', 0):.1f} | "
                      f"{'—' if forest is None else f'{forest:.1f}'} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--config", default="best/default")
    r.add_argument("--env", nargs="+", required=True, help="ENV_ID:ENV_STEPS")
    r.add_argument("--seeds", nargs="+", type=int, default=[2, 3, 4, 5, 6])
    r.add_argument("--arms", nargs="+", default=["rrt", "dqn", "sb3_dqn"])
    r.add_argument("--set", action="append", default=[])
    r.add_argument("--out", default="results/heldout")
    t = sub.add_parser("table")
    t.add_argument("dir")
    f = sub.add_parser("forests")
    f.add_argument("dirs", nargs="+")
    args = ap.parse_args()
    {"run": run, "table": table, "forests": forests}[args.cmd](args)


if __name__ == "__main__":
    main()
