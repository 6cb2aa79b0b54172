"""`rrt-ray report DIR`: every run folder under DIR -> paper-style tables, convergence and coverage plots.

A run folder is what `rrt-ray run` writes (config.yaml, evaluations.csv, summary.json, buffers/<arm>.npz).
DIR may be one run folder, a folder of them, or a Tune experiment folder (one run folder per trial,
beside Tune's own files, which are ignored). Runs are grouped by env, arm and every config field that
differs across the env's runs (seed and labels aside); each group's figures are taken over its seeds.
"""

from __future__ import annotations

import functools
import json
import math
import time
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from rrt_ray.config import Config, ConfigError
from rrt_ray.evaluation.results import selection_figures
from rrt_ray.report.common import GRID, STATE_PLANES, ArmRun, _pct, _show

ARM_ORDER = ["rrt", "rllib_rrt", "dqn", "rllib_dqn", "sb3_dqn", "fixed_buffer"]
LABEL_FIELDS = {"run.seed", "run.name", "run.out_dir", "run.progress", "run.arms"}
"""config fields that label a run rather than change an arm's result: never a table column"""


# -- coverage and winning samples (pure numpy) ----------------------------------------------------
def grid_counts(x: np.ndarray, y: np.ndarray, x_range, y_range, bins: int = GRID) -> tuple[np.ndarray, int]:
    """Transitions per cell of a bins x bins grid on fixed bounds, and how many fell outside it."""
    ix, iy = _cells(x, *x_range, bins), _cells(y, *y_range, bins)
    inside = (ix >= 0) & (iy >= 0)
    counts = np.zeros((bins, bins), np.int64)
    np.add.at(counts, (ix[inside], iy[inside]), 1)
    return counts, int((~inside).sum())


def _cells(v, lo: float, hi: float, bins: int) -> np.ndarray:
    v = np.asarray(v, np.float64)
    ok = np.isfinite(v) & (v >= lo) & (v <= hi)
    idx = np.full(v.shape, -1, np.int64)
    idx[ok] = np.minimum(np.floor((v[ok] - lo) / (hi - lo) * bins), bins - 1)  # hi belongs to the last cell
    return idx


def coverage(counts: np.ndarray) -> float:
    """Share of the grid's cells that hold at least one transition."""
    return float((counts > 0).mean())


def winning_ratio(terminated: np.ndarray, goal_on_termination: bool | None) -> float | None:
    """Share of transitions that ended at the goal; None where termination is failure (CartPole)."""
    if not goal_on_termination or len(terminated) == 0:
        return None
    return float(np.mean(terminated))


def buffer_stats(npz: Path, env_id: str, goal_on_termination: bool | None, sha256: str | None = None) -> dict | None:
    """sha256: the digest the arm recorded in its checkpoint (None: none recorded, the file is read as it is)."""
    if not npz.is_file():
        if sha256 is not None:
            raise ConfigError(f"report: {npz} is missing (its arm finished and wrote it; checkpoint/arms.json "
                              f"records its sha256)")
        return None
    if sha256 is not None:
        from rrt_ray.runs.run_files import file_sha256

        if file_sha256(npz) != sha256:
            raise ConfigError(f"report: {npz} does not match the sha256 its arm recorded in checkpoint/arms.json "
                              f"(torn or altered, {npz.stat().st_size} bytes)")
    try:
        with np.load(npz, allow_pickle=False) as d:
            obs, terminated = d["obs"], d["terminated"].astype(bool)
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as err:
        raise ConfigError(f"report: {npz} is not a readable buffer ({npz.stat().st_size} bytes; "
                          f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})") from None
    out = {"n": int(len(obs)), "winning_ratio": winning_ratio(terminated, goal_on_termination),
           "counts": None, "coverage": None, "outside": 0}
    plane = STATE_PLANES.get(env_id)
    if plane is not None and len(obs):
        counts, outside = grid_counts(*plane.project(obs), plane.x_range, plane.y_range)
        out.update(counts=counts, coverage=coverage(counts), outside=outside)
    return out


# -- finding and loading runs ----------------------------------------------------------------------
def find_run_dirs(root: Path) -> tuple[list[Path], list[Path]]:
    """Run folders under root (root itself included), and unfinished ones (evaluations.csv, no summary)."""
    done = sorted({p.parent for p in root.rglob("summary.json") if (p.parent / "config.yaml").is_file()})
    unfinished = sorted({p.parent for p in root.rglob("evaluations.csv") if not (p.parent / "summary.json").exists()})
    return done, unfinished


def load_run(run_dir: Path) -> list[ArmRun]:
    # a field an older run's config.yaml lacks takes today's default, so it does not split the groups
    config = {**_defaults(), **_flatten(yaml.safe_load((run_dir / "config.yaml").read_text()) or {})}
    summary = json.loads((run_dir / "summary.json").read_text())
    if not isinstance(summary, dict) or not isinstance(summary.get("arms"), dict):
        raise ConfigError(f"report: {run_dir / 'summary.json'} is not a run summary (a {type(summary).__name__}; "
                          f"expected a mapping with 'arms', as `rrt-ray run` writes)")
    recorded = _recorded_buffers(run_dir)
    evals = pd.read_csv(run_dir / "evaluations.csv") if (run_dir / "evaluations.csv").is_file() else pd.DataFrame(
        columns=["arm", "phase", "updates", "env_steps", "eval/return_mean"])
    env = summary.get("env") or config["env.id"]
    threshold, goal = summary.get("solved_threshold"), None
    try:
        from rrt_ray.envs import get_spec

        spec = get_spec(env)
        threshold, goal = (spec.solved_threshold if threshold is None else threshold), spec.goal_on_termination
    except Exception:  # an env this checkout cannot build: report without its facts
        pass
    runs = []
    for arm, fig in summary["arms"].items():
        rows = evals[evals["arm"] == arm]
        runs.append(ArmRun(run_dir, env, arm, int(summary.get("seed", config.get("run.seed", 0))), config,
                           _figures(fig, rows, threshold), rows, threshold,
                           buffer_stats(run_dir / "buffers" / f"{arm}.npz", env, goal, recorded.get(arm))))
    return runs


def _recorded_buffers(run_dir: Path) -> dict[str, str]:
    """Each finished arm's buffer digest, from the run's checkpoint (none when it has no readable one)."""
    from rrt_ray.runs.checkpoint import read_arms

    try:
        arms = read_arms(run_dir / "checkpoint" / "arms.json")
    except ConfigError:  # a damaged checkpoint matters to a resume; the report reads the run's own files
        return {}
    return {arm: e["buffer_sha256"] for arm, e in arms.items() if e.get("buffer_sha256")}


@functools.cache
def _defaults() -> dict:
    """Today's config defaults, flattened (computed once per process)."""
    return _flatten(Config().model_dump(mode="json"))


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _figures(fig: dict, rows: pd.DataFrame, threshold: float | None) -> dict:
    own = rows[rows["phase"] != "guide"].sort_values("updates", kind="stable")
    fig = dict(fig)
    if "eval_return_mean" not in fig and len(own):
        fig["eval_return_mean"] = float(own["eval/return_mean"].iloc[-1])
    if "paper_style_best" not in fig and "eval/paper_style_return" in own:
        fig["paper_style_best"] = float(own["eval/paper_style_return"].max())
    if "env_steps" not in fig and len(own):
        fig["env_steps"] = int(own["env_steps"].max())
    if "selected_eval_mean" not in fig:
        # a summary without the validation-picked figures (an older run): pick them from the rows' validation
        # means; rows without any give None, never a figure picked on the test seeds
        fig.update(selection_figures(own.to_dict("records"), threshold))
    return fig


# -- the table -------------------------------------------------------------------------------------
def varying_fields(configs: list[dict]) -> list[str]:
    """Config fields (dotted) whose value differs across the configs, labels and seed aside."""
    keys = sorted(set().union(*configs))
    return [k for k in keys if k not in LABEL_FIELDS and len({_key(c.get(k)) for c in configs}) > 1]


def _key(v) -> str:
    return json.dumps(v, sort_keys=True)


def _order(v):
    return (0, v, "") if isinstance(v, (int, float)) and not isinstance(v, bool) else (1, 0, _key(v))


def group_runs(runs: list[ArmRun]) -> dict[str, tuple[list[str], dict[tuple, list[ArmRun]]]]:
    """env -> (varying fields, {(arm, value, ...): [ArmRun per seed]}), in table order."""
    out = {}
    for env in sorted({r.env for r in runs}):
        env_runs = [r for r in runs if r.env == env]
        fields = varying_fields(list({id(r.config): r.config for r in env_runs}.values()))
        groups: dict[tuple, list[ArmRun]] = {}
        for r in env_runs:
            groups.setdefault((r.arm, *(_key(r.config.get(f)) for f in fields)), []).append(r)
        order = sorted(groups, key=lambda g: (_arm_rank(g[0]), *(_order(json.loads(v)) for v in g[1:])))
        out[env] = (fields, {g: sorted(groups[g], key=lambda r: r.seed) for g in order})
    return out


def _arm_rank(arm: str) -> tuple:
    return (ARM_ORDER.index(arm), "") if arm in ARM_ORDER else (len(ARM_ORDER), arm)


def summarise(group: list[ArmRun]) -> dict:
    """One table row: each figure over the group's seeds (std = sample std, ddof 1)."""
    f = [r.figures for r in group]
    solved = [x["updates_to_solve"] for x in f if x.get("updates_to_solve") is not None]
    phases: dict[str, list[int]] = {}
    for x in f:
        for k, v in (x.get("env_steps_by_phase") or {}).items():
            phases.setdefault(k, []).append(v)
    buf = [r.buffer for r in group if r.buffer is not None]
    win = [b["winning_ratio"] for b in buf if b["winning_ratio"] is not None]
    if not buf:  # no buffers saved: the tree's own count, where there is one
        win = [x["tree"]["tree/winning_sample_ratio"] for x in f if "tree/winning_sample_ratio" in x.get("tree", {})]
    cov = [b["coverage"] for b in buf if b["coverage"] is not None]
    row = {"n_seeds": len(group), "seeds": " ".join(str(r.seed) for r in group)}
    for name, key in [("selected", "selected_eval_mean"), ("final", "eval_return_mean"),
                      ("paper_style_best", "paper_style_best")]:
        row[f"{name}_mean"], row[f"{name}_std"] = _mean_std([x.get(key) for x in f])
    row["n_validated"] = sum(x.get("selected_eval_mean") is not None for x in f)
    chosen = [x["selected_eval_mean"] for x in f if x.get("selected_eval_mean") is not None]
    row["selected_median"] = float(np.median(chosen)) if chosen else math.nan
    threshold = group[0].threshold
    row["n_selected_at_threshold"] = sum(v >= threshold for v in chosen) if threshold is not None else math.nan
    row["env_steps"] = _mean_std([x.get("env_steps") for x in f])[0]
    row["env_steps_by_phase"] = " + ".join(f"{k} {np.mean(v):,.0f}" for k, v in phases.items())
    row["updates_to_solve_median"] = float(np.median(solved)) if solved else math.nan
    row["n_solved"] = len(solved)
    row["solve_test_mean"] = _mean_std([x.get("solve_test_mean") for x in f])[0]
    row["winning_ratio"], row["winning_ratio_std"] = _mean_std(win)
    row["coverage"], row["coverage_std"] = _mean_std(cov)
    return row


def _mean_std(values) -> tuple[float, float]:
    v = np.array([x for x in values if x is not None], np.float64)
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else math.nan


def build_table(grouped) -> pd.DataFrame:
    rows = []
    for env, (fields, groups) in grouped.items():
        for (arm, *values), group in groups.items():
            rows.append({"env": env, "arm": arm, **{f: _show(json.loads(v)) for f, v in zip(fields, values)},
                         **summarise(group)})
    table = pd.DataFrame(rows)
    lead = ["env", "arm", *sorted({f for fields, _ in grouped.values() for f in fields})]
    return table[lead + [c for c in table.columns if c not in lead]]


def _num(x: float, fmt: str = ".1f") -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, fmt)


def _pm(mean: float, std: float) -> str:
    return _num(mean) if math.isnan(std) else f"{_num(mean)} ± {_num(std)}"


def markdown_row(row: pd.Series, fields: list[str]) -> list[str]:
    steps = _num(row.env_steps, ",.0f") + (f" ({row.env_steps_by_phase})" if row.env_steps_by_phase else "")
    solve = (f"{row.updates_to_solve_median:g}" if row.n_solved else "—") + f" ({row.n_solved}/{row.n_seeds} solved)"
    selected = _pm(row.selected_mean, row.selected_std)
    if row.n_validated < row.n_seeds:  # seeds without validation seeds count as unsolved: say so
        note = f"{row.n_validated}/{row.n_seeds} seeds with validation"
        selected, solve = f"{selected} ({note})", f"{solve}; {note}"
    median = _num(row.selected_median)
    if row.n_validated and not math.isnan(row.n_selected_at_threshold):
        median += f" ({int(row.n_selected_at_threshold)}/{row.n_validated} ≥ solved)"
    return [row.arm, *[str(row[f]) for f in fields], f"{row.n_seeds} ({row.seeds.replace(' ', ', ')})",
            selected, median, _pm(row.final_mean, row.final_std), steps, solve, _num(row.paper_style_best_mean),
            _pct(row.winning_ratio), _pct(row.coverage)]


COLUMNS = ["seeds (n)", "selected eval return", "selected: median over seeds", "final eval return", "env steps (all phases)",
           "updates-to-solve (validation)", "paper_style best †", "winning-sample ratio", f"coverage ({GRID}×{GRID})"]


def markdown(root: Path, table: pd.DataFrame, grouped, plots: dict, notes: list[str], n_dirs: int) -> str:
    lines = [f"# RRT-RL report: `{root}`", "",
             f"{n_dirs} run folder(s), generated {time.strftime('%Y-%m-%d %H:%M')}. Rows are grouped by arm and every "
             "config field that differs across an env's runs (seed aside); each figure is over the group's seeds, "
             "mean ± sample std (ddof = 1).", ""]
    for env, (fields, _) in grouped.items():
        t = table[table["env"] == env]
        thr = next(r.threshold for g in grouped[env][1].values() for r in g)
        lines += [f"## {env}" + (f" (solved at ≥ {thr:g})" if thr is not None else ""), ""]
        if fields:
            lines += ["Varies across these runs: " + ", ".join(
                f"`{f}` ({', '.join(dict.fromkeys(t[f]))})" for f in fields) + ".", ""]
        head = ["arm", *[f"`{f}`" for f in fields], *COLUMNS]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(markdown_row(r, fields)) + " |" for _, r in t.iterrows()]
        lines.append("")
        for kind, paths in plots.get(env, {}).items():
            lines += [f"![{kind} {p.stem}]({p.name})" for p in paths] + [""]
    lines += [
        "**Columns.** Every evaluation scores the greedy policy on two disjoint sets of fixed seeds, Gymnasium's "
        "standard rewards: *validation* seeds, used only to choose snapshots, and *test* seeds, the only ones "
        "reported. *selected eval return*: in each seed's run, the evaluation with the best validation mean "
        "(ties: the best neighbours in its phase, then the earliest); its test mean, then mean ± std over seeds; *selected: median*: the median of those "
        "test means, with how many seeds' selected snapshots reach the solved threshold. *final eval return*: each seed's last "
        "evaluation, test mean, then mean ± std over seeds. For `rrt` both are the fresh agent trained on the "
        "forest (the guide's own training shows only in the plots). *env steps*: every env step of every phase, "
        "mean over seeds. *updates-to-solve (validation)*: the first evaluation whose validation mean reaches the "
        "threshold, median over the seeds that solved (report.csv has the test mean there, `solve_test_mean`). "
        "† *paper_style best*: the "
        "paper's figure, the best single greedy episode from one fixed start under the training reward; not "
        "comparable across setups. *winning-sample ratio*: share of the buffer's transitions that terminated at the "
        "goal (n/a for CartPole, where termination is failure). *coverage*: share of the cells of a fixed "
        f"{GRID}×{GRID} grid on the env's state plane (bounds below) holding at least one buffer observation; mean "
        "over seeds.", "",
        "State planes: " + "; ".join(f"{env} {p.x_label} ∈ [{p.x_range[0]:.3g}, {p.x_range[1]:.3g}] × {p.y_label} ∈ "
                                     f"[{p.y_range[0]:.3g}, {p.y_range[1]:.3g}]" for env, p in STATE_PLANES.items()) + ".",
    ]
    if notes:
        lines += ["", "**Notes.**", *[f"- {n}" for n in notes]]
    return "\n".join(lines) + "\n"


# -- plots -----------------------------------------------------------------------------------------
def main(dir: str | Path, out: str | Path | None = None) -> Path:
    """Write report.md, report.csv and the PNGs for every run folder under `dir`; returns the folder written."""
    root = Path(dir)
    if not root.is_dir():
        raise ConfigError(f"report: {str(root)!r} is not a folder (expected a run folder or a folder holding run folders)")
    run_dirs, unfinished = find_run_dirs(root)
    runs, notes = [], []
    diverged = 0
    for d in run_dirs:
        try:
            runs += load_run(d)
            summary = json.loads((d / "summary.json").read_text())
            for div in summary.get("diverged", []):
                stopped = div["arm"].split(":")[0] not in summary["arms"]
                diverged += stopped
                notes.append(f"diverged: {div['arm']} at update {div['update']} ({div['quantity']}={div['value']}) in "
                             f"`{d}`; " + ("the arm was stopped and is not in the tables" if stopped else
                                           "the arm went on (learner.on_divergence=warn): its figures are in the tables"))
        except ConfigError:  # a damaged file of a finished run: one line naming it, not a silent gap in the tables
            raise
        except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError) as err:
            notes.append(f"skipped `{d}`: {type(err).__name__}: {err}")
    notes += [f"unfinished (evaluations.csv but no summary.json), not in the tables: `{d}`" for d in unfinished]
    if not runs:
        extra = f"; {len(unfinished)} unfinished run folder(s) without summary.json" if unfinished else ""
        extra += f"; {diverged} diverged arm(s), stopped before they finished" if diverged else ""
        unreadable = len(notes) - len(unfinished) - diverged
        extra += f"; {unreadable} unreadable" if unreadable else ""
        raise ConfigError(f"report: no run folders under {str(root)!r} (expected summary.json with config.yaml beside "
                          f"it, as `rrt-ray run` writes{extra})")
    seen: dict[tuple, Path] = {}
    for r in runs:
        key = (r.env, r.arm, r.seed, _key({k: v for k, v in r.config.items() if k not in LABEL_FIELDS}))
        if key in seen:
            notes.append(f"{r.env} {r.arm} seed {r.seed}: same config in `{seen[key]}` and `{r.path}`; both counted")
        seen.setdefault(key, r.path)
    out = Path(out) if out is not None else root / "report"
    out.mkdir(parents=True, exist_ok=True)
    grouped = group_runs(runs)
    table = build_table(grouped)
    from rrt_ray.report.plots import plot_all  # matplotlib only when plotting

    plots = plot_all(grouped, out)
    table.to_csv(out / "report.csv", index=False)
    (out / "report.md").write_text(markdown(root, table, grouped, plots, notes, len(run_dirs)))
    return out
