"""`rrt-ray sweep`: every arm as a Tune trial, one trainable, Tune's own checkpointing and logging.

Each trial writes an ordinary run folder (config.yaml, evaluations.csv, summary.json, buffers/)
under its Tune trial directory, so `rrt-ray report` reads sweeps and single runs alike.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from rrt_ray.config import ConfigError, build_config
from rrt_ray.distributed.ray_start import start_ray
from rrt_ray.tune.sweep import load_sweep, trial_name, trial_overrides

REPORT_KEYS = ("updates", "env_steps", "wall_s", "eval/return_mean", "eval/return_std", "eval/return_min",
               "eval/return_max", "eval/episodes", "eval/paper_style_return", "eval/val_return_mean",
               "eval/val_return_std", "learner/td_loss")
"""what each evaluation reports to Tune. Nothing here ranks trials; anything that does (a scheduler, a search
algorithm, `ResultGrid.get_best_result`, a checkpoint score) should rank on `eval/val_return_mean` (the
validation seeds), never on `eval/return_mean` (the test seeds it reports)"""


def trainable(params: dict[str, Any]) -> None:
    """One trial: build its config, run its arm, report each evaluation to Tune with a checkpoint."""
    import torch
    from ray import tune

    from rrt_ray.arms.run import run

    torch.set_num_threads(1)
    cfg = trial_config(params)
    # the trial's folder under the sweep's --out (a local path), written in place: get_trial_dir() names a staging
    # folder in Ray's temp dir, and a different one in a reused actor, which Tune does not copy back
    run_dir = Path(tune.get_context().get_storage().trial_fs_path) / "run"
    resume = None
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:  # a retry after the trial's process died: continue from the last report
        resume = checkpoint.to_directory(tempfile.mkdtemp(prefix="rrt-resume-"))

    def on_row(row: dict) -> None:
        metrics = {k: row[k] for k in REPORT_KEYS if k in row}
        metrics["phase"] = row.get("phase", "")
        ckpt_dir = run_dir / "checkpoint"
        if row.get("phase") != "guide" and ckpt_dir.is_dir():
            with tempfile.TemporaryDirectory() as tmp:
                shutil.copytree(ckpt_dir, tmp, dirs_exist_ok=True)
                tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))
        else:
            tune.report(metrics)

    from rrt_ray.errors import DivergenceError

    try:
        # a retry that died before its first checkpoint starts its own trial folder afresh
        run(cfg, run_dir, resume=resume, on_row=on_row, overwrite=resume is None)
    except DivergenceError as err:  # not a fault a retry could cure: the trial ends, its summary says why
        print(f"rrt-ray: trial stopped: {err}", file=sys.stderr)


def trial_config(params: dict[str, Any]):
    """The config of the trial Tune hands these params (its grid point, the search's samples, the sweep's base)."""
    sampled = {k: v for k, v in params.items() if k not in ("trial", "_sweep")}
    sweep = params["_sweep"]
    overrides = {**sweep["fixed"], **trial_overrides(params["trial"]), **sampled, "run.progress": False}
    return build_config(sweep["base"], overrides)


def trial_resources(params: dict[str, Any]):
    """resources() of the trial's own config (a swept explorer.num_actors or learner.restarts sizes its group)."""
    from rrt_ray.distributed.tasks import learners_on_ray

    cfg = trial_config(params)
    extra = cfg.learner.restarts - 1 if learners_on_ray(cfg) else 0
    return resources(cfg.explorer.num_actors, cfg.explorer.cpus_per_actor, extra)


def resources(num_actors: int, cpus_per_actor: float, extra_learners: int = 0):
    """The trial itself plus one bundle per explorer actor it starts and one per learner.restarts' learner it
    trains on a Ray task beside its own (its children land in the group)."""
    from ray import tune

    return tune.PlacementGroupFactory([{"CPU": 1}] + [{"CPU": cpus_per_actor}] * num_actors
                                      + [{"CPU": 1}] * extra_learners)


def sweep(path: str, overrides: dict[str, Any] | None = None, resume: bool | str = False, out_dir: str | None = None):
    """resume: True continues the earlier sweep of this name (refused if there is none), "auto" continues it if
    there is one and starts it otherwise, False starts it (refused if there is one: its trials would mix)."""
    spec, base, trials = load_sweep(path, overrides)
    name = spec.name or Path(path).stem
    storage = Path(out_dir or spec.out_dir).resolve()
    experiment = storage / name
    resume = resumes(storage, name, resume)
    from rrt_ray.arms.budget import check_memory

    for trial in trials:  # each grid point's sizes, before Ray starts (a sampled search axis keeps the base's)
        check_memory(build_config(base["base"], {**base["fixed"], **trial_overrides(trial)}),
                     hint="lower it in the sweep (each trial runs on one machine)")
    from ray import tune  # late: ~4 s of imports, after every check of the sweep file has passed

    start_ray()
    fn = tune.with_resources(trainable, trial_resources)
    if resume:
        tuner = tune.Tuner.restore(str(experiment), trainable=fn, resume_unfinished=True, resume_errored=True)
    else:
        param_space = {"trial": tune.grid_search(trials), "_sweep": base, **_search_space(spec.search)}
        tuner = tune.Tuner(
            fn,
            param_space=param_space,
            # reuse_actors: the next trial runs in the finished one's process, its imports (torch, RLlib) already
            # paid; run() keeps nothing between runs, and each pool closes its explorer actors when it ends
            tune_config=tune.TuneConfig(num_samples=spec.num_samples, max_concurrent_trials=spec.max_concurrent_trials,
                                        trial_dirname_creator=lambda t: _dirname(t), reuse_actors=True),
            run_config=tune.RunConfig(
                name=name, storage_path=str(storage),
                failure_config=tune.FailureConfig(max_failures=spec.max_failures),
                # the latest two (no score attribute): they are for retries, not for picking a best snapshot
                checkpoint_config=tune.CheckpointConfig(num_to_keep=2),
                verbose=1,
            ),
        )
    grid = tuner.fit()
    errors = [r.error for r in grid if r.error is not None]
    return experiment, grid, errors


def resumes(storage: Path, name: str, resume: bool | str) -> bool:
    """Whether the sweep continues the experiment `storage / name`, checked before Ray starts (nothing is written
    when refused)."""
    experiment = storage / name
    earlier = (experiment / "tuner.pkl").is_file()
    if resume == "auto":
        return earlier
    if resume and not earlier:
        what = "no such folder" if not experiment.is_dir() else "no tuner.pkl there (not a Tune experiment)"
        raise ConfigError(f"sweep --resume: no earlier sweep {name!r} in {str(storage)!r} ({experiment}: {what}); "
                          f"start it without --resume (or give the --out it ran with)")
    if not resume and earlier:  # a fresh grid beside the earlier trials: the report would count both
        raise ConfigError(f"sweep: {str(storage)!r} already holds a sweep {name!r} ({experiment}); continue it with "
                          f"--resume (or --auto-resume), or start a new one under another --out or sweep name")
    return bool(resume)


def diverged(grid) -> list[str]:
    """Trial folders whose run stopped on a divergence (learner.on_divergence: stop): finished for Tune, not
    a result."""
    out = []
    for r in grid:
        summary = Path(r.path) / "run" / "summary.json"
        if summary.is_file() and json.loads(summary.read_text()).get("status") == "diverged":
            out.append(str(r.path))
    return out


def unfinished(grid, expected: int) -> int:
    """How many of the sweep's `expected` trials neither finished (run/summary.json) nor failed: a Ctrl-C stopped
    the sweep before them. Tune creates a trial only when it can start it, so the grid a Ctrl-C leaves can lack
    the trials not begun: they count as well."""
    ended = [r for r in grid if r.error is not None or (Path(r.path) / "run" / "summary.json").is_file()]
    return expected - len(ended)


def trial_count(path: str, overrides: dict[str, Any] | None = None) -> int:
    """The trials a sweep file asks for: every grid point `num_samples` times."""
    spec, _, trials = load_sweep(path, overrides)
    return len(trials) * spec.num_samples


def _dirname(trial) -> str:
    t = trial.config["trial"]
    return f"{trial.trial_id}_{trial_name(t)}".replace("/", "_")[:120]


def _search_space(search: dict) -> dict:
    from ray import tune

    space = {}
    for key, spec in search.items():
        kind, args = next(iter(spec.items()))
        space[key] = {"choice": lambda a: tune.choice(a), "uniform": lambda a: tune.uniform(*a),
                      "loguniform": lambda a: tune.loguniform(*a), "randint": lambda a: tune.randint(*a)}[kind](args)
    return space
