"""Where a run's outputs go: resolved config, per-evaluation CSV (appended as it runs), summary."""

from __future__ import annotations

import csv
import json
import math
import os
import time
from pathlib import Path

CSV_COLUMNS = [
    "arm", "phase", "updates", "env_steps", "wall_s",
    "eval/return_mean", "eval/return_std", "eval/return_min", "eval/return_max", "eval/episodes",
    "eval/paper_style_return", "eval/val_return_mean", "eval/val_return_std", "eval/val_episodes",
    "learner/td_loss", "learner/q_mean", "eval/success_rate", "eval/val_success_rate",
]
VAL_KEY = "eval/val_return_mean"
"""the validation mean: snapshots are picked on it, never on the test mean they report"""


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
    """Write through a temporary file, flushed to disk, then renamed: a crash leaves the old file or the new."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # a full disk, an interrupt: no half-written .tmp left beside the file
        tmp.unlink(missing_ok=True)
        raise


RUN_FILES = ("config.yaml", "evaluations.csv", "summary.json", "summary.md", "checkpoint", "buffers", "policies")
"""what a run writes into its folder: a folder holding any of them holds a run"""


def holds_run(path: Path) -> list[str]:
    """The run files already in `path` (empty when it is a new or an unrelated folder)."""
    path = Path(path)
    return [name for name in RUN_FILES if (path / name).exists()] if path.is_dir() else []


def clear_run(path: Path) -> None:
    """--overwrite: remove an earlier run's files (and only those) from its folder."""
    import shutil

    for name in holds_run(path):
        target = Path(path) / name
        shutil.rmtree(target) if target.is_dir() else target.unlink()


class Recorder:
    """Appends one CSV row per evaluation and flushes it, so a crash keeps every finished row."""

    def __init__(self, run_dir: Path, on_row=None):
        self.run_dir = Path(run_dir)
        self.on_row = on_row
        self.csv_path = self.run_dir / "evaluations.csv"
        new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        self._fh = open(self.csv_path, "a", newline="")
        self._writer = csv.DictWriter(self._fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        if new:
            self._writer.writeheader()
            self._fh.flush()
        self.rows: list[dict] = []

    def log(self, row: dict) -> None:
        self.rows.append(row)
        self._writer.writerow(row)
        self._fh.flush()
        if self.on_row is not None:
            self.on_row(row)

    def close(self) -> None:
        self._fh.close()


def _val(row: dict) -> float | None:
    v = row.get(VAL_KEY)
    return None if v is None or math.isnan(float(v)) else float(v)


def _score(val: float, neighbours: list[float], index: int) -> tuple[float, float, int]:
    """The selection rule as a sort key: the validation mean, then (ties: a validation ceiling such as CartPole's
    500 holds no information) the mean of the same phase's neighbouring rows' validation means, so the middle of a
    plateau beats its first row, which may be the top of a swing; then the earliest."""
    return val, (sum(neighbours) / len(neighbours) if neighbours else -math.inf), -index


def select_snapshot(rows: list[dict]) -> dict | None:
    """The evaluation row with the highest validation mean (ties: the one whose neighbours in its phase score
    best, then the earliest); None without validation. Context.keep holds the weights of the same row, by the
    same rule (SnapshotKeeper), as the rows come."""
    by_phase: dict = {}
    for i, row in enumerate(rows):
        if _val(row) is not None:
            by_phase.setdefault(row.get("phase"), []).append(i)
    best, key = None, None
    for idx in by_phase.values():
        for k, i in enumerate(idx):
            near = [_val(rows[j]) for j in idx[max(k - 1, 0):k] + idx[k + 1:k + 2]]
            score = _score(_val(rows[i]), near, i)
            if key is None or score > key:
                best, key = rows[i], score
    return best


class SnapshotKeeper:
    """select_snapshot's rule over one arm:phase's rows as they come, holding the payloads (weights) of at most
    two rows: the best settled row, and the newest row while it can still win and its next neighbour is unknown.
    Without validation means, the latest row."""

    def __init__(self, vals: list[float] | None = None, best: dict | None = None, tail: dict | None = None):
        self.vals = list(vals or [])  # every validation mean so far, in order
        self.best, self.tail = best, tail  # {"row", "payload", "index"}

    def add(self, row: dict, payload) -> None:
        v = _val(row)
        if v is None:
            self.best, self.tail = {"row": row, "payload": payload, "index": len(self.vals)}, None
            return
        self.vals.append(v)
        self._settle()  # the newest row is the tail's next neighbour
        if self.best is None or v >= _val(self.best["row"]):
            self.tail = {"row": row, "payload": payload, "index": len(self.vals) - 1}

    def _settle(self) -> None:
        """The tail's neighbours are all in vals (its next one came, or none will): it wins or is let go."""
        if self.tail is not None and (self.best is None or self._score(self.tail["index"]) > self._score(
                self.best["index"])):
            self.best = self.tail
        self.tail = None

    def _score(self, i: int) -> tuple:
        return _score(self.vals[i], self.vals[max(i - 1, 0):i] + self.vals[i + 1:i + 2], i)

    def result(self) -> tuple[dict, object] | None:
        """(row, payload) of the row select_snapshot picks among those so far (the newest has no next neighbour)."""
        held = SnapshotKeeper(self.vals, self.best, self.tail)
        held._settle()
        return None if held.best is None else (held.best["row"], held.best["payload"])


def solve_row(rows: list[dict], threshold: float) -> dict | None:
    """The first evaluation row whose validation mean reaches the threshold; None if none does."""
    return next((r for r in rows if _val(r) is not None and _val(r) >= threshold), None)


def updates_to_solve(rows: list[dict], threshold: float) -> int | None:
    row = solve_row(rows, threshold)
    return None if row is None else int(row["updates"])


def selection_figures(rows: list[dict], threshold: float | None) -> dict:
    """The figures picked on the validation seeds, each reporting the test scores of the row it picked.

    selected_*: the snapshot with the best validation mean; updates_to_solve / solve_test_mean: the first
    snapshot whose validation mean reaches the threshold. All None when the rows carry no validation mean.
    """
    sel = select_snapshot(rows)
    solved = solve_row(rows, threshold) if threshold is not None else None
    return {
        "selected_eval_mean": None if sel is None else float(sel["eval/return_mean"]),
        "selected_eval_std": None if sel is None else float(sel["eval/return_std"]),
        "selected_val_mean": None if sel is None else _val(sel),
        "selected_updates": None if sel is None else int(sel["updates"]),
        "selected_phase": None if sel is None else sel.get("phase"),
        "selected_success_rate": None if sel is None else _float(sel.get("eval/success_rate")),
        "updates_to_solve": None if solved is None else int(solved["updates"]),
        "solve_test_mean": None if solved is None else float(solved["eval/return_mean"]),
    }


def _float(v) -> float | None:
    """A CSV cell as a float; None where it is missing or empty (rows written before the column existed)."""
    return None if v is None or v == "" or (isinstance(v, float) and math.isnan(v)) else float(v)


def _fmt(x, spec: str = ".1f") -> str:
    return "—" if x is None else format(x, spec)


def summary_markdown(summary: dict) -> str:
    val = summary.get("validation_episodes", 0)
    lines = [
        f"# {summary['name']} — {summary['env']} (seed {summary['seed']})",
        "",
        f"Evaluator: greedy policy, {summary['eval_episodes']} episodes from fixed test seeds, standard rewards; "
        f"solved at ≥ {summary['solved_threshold']:g}. "
        + (f"*selected*: the snapshot with the best mean over {val} separate validation seeds, reported on the test "
           f"seeds; *updates-to-solve*: the first snapshot whose validation mean reaches the threshold. " if val else
           "No validation seeds (eval.validation_episodes 0): no snapshot is selected and updates-to-solve is not "
           "reported. ")
        + f"`paper_style` = best single greedy episode from reset(seed={summary['paper_style_seed']}) under the "
        f"training reward (not comparable across setups).",
        "",
        "| arm | selected eval return (mean ± std) | at updates | final eval return (mean ± std) | env steps (all phases) "
        "| updates | updates-to-solve (validation) | paper_style best | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for arm, a in summary["arms"].items():
        steps = a["env_steps"]
        detail = " + ".join(f"{k} {v:,}" for k, v in a["env_steps_by_phase"].items())
        selected = "—" if a.get("selected_eval_mean") is None else (
            f"{a['selected_eval_mean']:.1f} ± {a['selected_eval_std']:.1f}")
        solve = "—" if a.get("updates_to_solve") is None else f"{a['updates_to_solve']} (test {a['solve_test_mean']:.1f})"
        lines.append(
            f"| {arm} | {selected} | {_fmt(a.get('selected_updates'), 'd')} | {a['eval_return_mean']:.1f} ± "
            f"{a['eval_return_std']:.1f} | {steps:,} ({detail}) | {a['updates']} | {solve} | "
            f"{a['paper_style_best']:.1f} | {a['wall_s']:.0f} |"
        )
    if summary.get("notes"):
        lines += ["", *[f"- {n}" for n in summary["notes"]]]
    return "\n".join(lines) + "\n"


def write_summary(run_dir: Path, summary: dict) -> None:
    atomic_write(run_dir / "summary.json", json.dumps(summary, indent=2))
    atomic_write(run_dir / "summary.md", summary_markdown(summary))
