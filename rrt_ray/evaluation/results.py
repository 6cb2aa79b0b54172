"""Where a run's outputs go: resolved config, per-evaluation CSV (appended as it runs), summary."""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path

CSV_COLUMNS = [
    "arm", "phase", "updates", "env_steps", "wall_s",
    "eval/return_mean", "eval/return_std", "eval/return_min", "eval/return_max", "eval/episodes",
    "eval/paper_style_return", "learner/td_loss", "learner/q_mean",
]


def new_run_dir(out_dir: str, name: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path(out_dir) / f"{name}-{stamp}"
    k = 1
    while path.exists():
        path = Path(out_dir) / f"{name}-{stamp}-{k}"
        k += 1
    path.mkdir(parents=True)
    return path


def atomic_write(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


class Recorder:
    """Appends one CSV row per evaluation and flushes it, so a crash keeps every finished row."""

    def __init__(self, run_dir: Path, on_row=None):
        self.run_dir = Path(run_dir)
        self.on_row = on_row
        self.csv_path = self.run_dir / "evaluations.csv"
        new = not self.csv_path.exists()
        self._fh = open(self.csv_path, "a", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        if new:
            self._writer.writeheader()
        self.rows: list[dict] = []

    def log(self, row: dict) -> None:
        self.rows.append(row)
        self._writer.writerow(row)
        self._fh.flush()
        if self.on_row is not None:
            self.on_row(row)

    def close(self) -> None:
        self._fh.close()


def updates_to_solve(rows: list[dict], threshold: float) -> int | None:
    for row in rows:
        if row["eval/return_mean"] >= threshold:
            return int(row["updates"])
    return None


def summary_markdown(summary: dict) -> str:
    lines = [
        f"# {summary['name']} — {summary['env']} (seed {summary['seed']})",
        "",
        f"Evaluator: greedy policy, {summary['eval_episodes']} episodes from fixed seeds, standard rewards; "
        f"solved at ≥ {summary['solved_threshold']:g}. `paper_style` = best single greedy episode from "
        f"reset(seed={summary['paper_style_seed']}) under the training reward (not comparable across setups).",
        "",
        "| arm | eval return (mean ± std) | best eval mean | env steps (all phases) | updates | updates-to-solve | paper_style best | wall s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for arm, a in summary["arms"].items():
        steps = a["env_steps"]
        detail = " + ".join(f"{k} {v:,}" for k, v in a["env_steps_by_phase"].items())
        solve = a["updates_to_solve"] if a["updates_to_solve"] is not None else "—"
        lines.append(
            f"| {arm} | {a['eval_return_mean']:.1f} ± {a['eval_return_std']:.1f} | {a['best_eval_mean']:.1f} | "
            f"{steps:,} ({detail}) | {a['updates']} | {solve} | {a['paper_style_best']:.1f} | {a['wall_s']:.0f} |"
        )
    if summary.get("notes"):
        lines += ["", *[f"- {n}" for n in summary["notes"]]]
    return "\n".join(lines) + "\n"


def write_summary(run_dir: Path, summary: dict) -> None:
    atomic_write(run_dir / "summary.json", json.dumps(summary, indent=2))
    atomic_write(run_dir / "summary.md", summary_markdown(summary))
