"""`rrt-ray demo` (`make demo`): a few arms from different configs, at one env-step budget, in one table.

A demo file (`configs/demo.yaml`) names entries, each one arm of one config. Entries that share a config
and its overrides run as one `run` (one run folder, several arms); every run gets the demo's seed and
`run.env_steps`, so every arm has the same env steps, every phase counted. The table's first line says
which entry won on the headline figure, the validation-selected snapshot's mean on the test seeds.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from rrt_ray.config import Arm, ConfigError, load_config, read_yaml, resolve_config


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)


class DemoEntry(_Strict):
    label: str = Field(min_length=1)
    """the row's name in the table, e.g. `rrt (best recipe)`"""
    config: str = Field(min_length=1)
    """a config file, or a shipped config's name (`best/cartpole`)"""
    arm: Arm
    """the arm of that config this entry shows"""
    set: dict[str, Any] = Field(default_factory=dict)
    """overrides of that config, as `--set` takes them (dotted keys)"""


class DemoFile(_Strict):
    name: str = "demo"
    """results go to `<out_dir>/<name>-<timestamp>/`, one run folder per config inside"""
    out_dir: str = "results"
    seed: int = Field(default=0, ge=0)
    """run.seed of every run"""
    env_steps: int = Field(ge=1)
    """run.env_steps of every run: the one env-step budget of every arm, every phase counted"""
    entries: list[DemoEntry] = Field(min_length=2)


def load_demo(ref: str | Path) -> DemoFile:
    path = resolve_config(ref)
    data = read_yaml(path, "demo")
    try:
        demo = DemoFile.model_validate(data or {})
    except ValidationError as err:
        e = err.errors()[0]
        field = ".".join(str(p) for p in e["loc"]) or "demo"
        raise ConfigError(f"demo {path}: {field}: {e['msg']}") from None
    labels = [e.label for e in demo.entries]
    if len(set(labels)) < len(labels):
        raise ConfigError(f"demo {path}: entries: each label at most once (got {labels})")
    return demo


def _runs(demo: DemoFile) -> list[tuple[str, dict[str, Any], list[DemoEntry]]]:
    """(config, overrides, entries) per run: the entries that share a config and its overrides run together."""
    runs: dict[tuple, tuple[str, dict[str, Any], list[DemoEntry]]] = {}
    for entry in demo.entries:
        key = (entry.config, tuple(sorted((k, repr(v)) for k, v in entry.set.items())))
        runs.setdefault(key, (entry.config, dict(entry.set), []))[2].append(entry)
    return list(runs.values())


def configs(demo: DemoFile) -> list[tuple[Any, str, list[DemoEntry]]]:
    """(resolved config, config name, entries) per run, with seed, budget and arms set: every check before
    anything runs."""
    out = []
    for config, overrides, entries in _runs(demo):
        arms = [e.arm for e in entries]
        if len(set(arms)) < len(arms):
            raise ConfigError(f"demo: entries {[e.label for e in entries]} name the same arm of {config} with the "
                              f"same overrides (one run cannot run an arm twice)")
        sets = {**overrides, "run.seed": demo.seed, "run.env_steps": demo.env_steps, "run.arms": arms}
        out.append((load_config(config, sets), config, entries))
    return out


def run_demo(demo: DemoFile, out: Path | None = None) -> tuple[Path, list[dict]]:
    """Run every entry; (the demo folder, one row per entry in the file's order)."""
    from rrt_ray.arms.run import check_run_dir, run
    from rrt_ray.evaluation.results import new_run_dir

    planned = configs(demo)
    names = []  # one sub-folder per run, named by its run.name (a second run of one name gets -2)
    for cfg, _, _ in planned:
        names.append(cfg.run.name if cfg.run.name not in names else f"{cfg.run.name}-{len(names) + 1}")
    if out is not None:
        for name in names:  # before the first run: a later one would be refused half-way
            check_run_dir(Path(out) / name)
    folder = Path(out) if out else new_run_dir(demo.out_dir, demo.name)
    rows: dict[str, dict] = {}
    t0 = time.perf_counter()
    for (cfg, config, entries), name in zip(planned, names):
        print(f"[rrt-ray] demo: {', '.join(e.label for e in entries)} ({config})", file=sys.stderr, flush=True)
        run_dir, summary = run(cfg, folder / name)
        for e in entries:
            arm = summary["arms"][e.arm]
            rows[e.label] = {"label": e.label, "config": config,
                             "selected": arm.get("selected_eval_mean"), "selected_std": arm.get("selected_eval_std"),
                             "final": arm["eval_return_mean"], "final_std": arm["eval_return_std"],
                             "env_steps": arm["env_steps"], "wall_s": arm["wall_s"], "run_dir": str(run_dir)}
    ordered = [rows[e.label] for e in demo.entries]
    (folder / "demo.md").write_text(table(ordered, demo, env_id=planned[0][0].env.id,
                                          wall_s=time.perf_counter() - t0) + "\n")
    return folder, ordered


def _score(row: dict) -> float:
    return row["selected"] if row["selected"] is not None else row["final"]


def headline(rows: list[dict], env_steps: int) -> str:
    """`rrt (best recipe) won: 498.9 vs dqn 194.6 at 5,000 env steps`: the best entry against the runner-up."""
    ranked = sorted(rows, key=_score, reverse=True)
    best, second = ranked[0], ranked[1]
    if _score(best) == _score(second):
        tied = [r["label"] for r in ranked if _score(r) == _score(best)]
        names = ", ".join(tied[:-1]) + f" and {tied[-1]}"
        return f"tie: {names} at {_score(best):.1f} each, at {env_steps:,} env steps"
    return f"{best['label']} won: {_score(best):.1f} vs {second['label']} {_score(second):.1f} at {env_steps:,} env steps"


def table(rows: list[dict], demo: DemoFile, env_id: str, wall_s: float | None = None) -> str:
    lines = [headline(rows, demo.env_steps), "",
             f"{env_id}, seed {demo.seed}; score = mean return over the test seeds of the snapshot the validation "
             f"seeds selected (final = the last snapshot)", "",
             "| entry | config | selected (test mean ± std) | final (test mean ± std) | env steps | arm wall s |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        sel = "—" if r["selected"] is None else f"{r['selected']:.1f} ± {r['selected_std']:.1f}"
        lines.append(f"| {r['label']} | {r['config']} | {sel} | {r['final']:.1f} ± {r['final_std']:.1f} | "
                     f"{r['env_steps']:,} | {r['wall_s']:.0f} |")
    if wall_s is not None:
        lines += ["", f"demo wall time {wall_s:.0f} s (after install); run folders under {Path(rows[0]['run_dir']).parent}"]
    return "\n".join(lines)
