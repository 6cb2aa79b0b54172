"""`rrt-ray run`: one config, the arms it names, one results folder."""

from __future__ import annotations

import importlib.util
import os
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from rrt_ray.arms import budget
from rrt_ray.arms.context import Context, arm_summary
from rrt_ray.arms.registry import arm_runner
from rrt_ray.config import Config, ConfigError
from rrt_ray.distributed.tasks import learners_on_ray
from rrt_ray.errors import DivergenceError
from rrt_ray.evaluation.results import Recorder, atomic_write, clear_run, holds_run, new_run_dir, write_summary
from rrt_ray.runs import checkpoint


def check_runnable(cfg: Config) -> None:
    """Cross-field checks that need the whole config (raised before anything is written)."""
    b = cfg.baselines
    if "dqn" in cfg.run.arms:
        total = b.dqn_env_steps or cfg.tree.n_samples
        if b.dqn_learning_starts >= total:
            raise ConfigError(
                f"baselines.dqn_learning_starts={b.dqn_learning_starts}: must be below the dqn arm's env steps ({total})")
    if "sb3_dqn" in cfg.run.arms and importlib.util.find_spec("stable_baselines3") is None:
        raise ConfigError(f"run.arms={cfg.run.arms!r}: sb3_dqn needs Stable-Baselines3: "
                          'pip install "stable-baselines3>=2.3" (a core dependency of rrt-ray: the install is incomplete)')
    if cfg.env.reward_shaping == "public_code" and cfg.env.id == "CartPole-v1":
        raise ConfigError("env.reward_shaping='public_code': the public code shapes only Acrobot-v1 and MountainCar-v0")


def show_progress(cfg: Config) -> bool:
    if cfg.run.progress is not None:
        return cfg.run.progress
    return sys.stderr.isatty() and not os.environ.get("CI")


def check_run_dir(run_dir: Path | None, overwrite: bool = False) -> None:
    """One run per folder: refuse a file, or a folder that holds a run (unless overwrite)."""
    if run_dir is None:
        return
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ConfigError(f"--out {str(run_dir)!r}: is a file, not a folder (give a new folder)")
    for parent in run_dir.parents:
        if parent.exists() and not parent.is_dir():
            raise ConfigError(f"--out {str(run_dir)!r}: {str(parent)!r} is a file, not a folder")
    found = holds_run(run_dir)
    if found and not overwrite:
        raise ConfigError(f"--out {str(run_dir)!r}: already holds a run ({', '.join(found)}); continue it with "
                          f"`rrt-ray run --resume {run_dir}`, give a new --out, or replace it with --overwrite")


def run(cfg: Config, run_dir: Path | None = None, resume: Path | str | None = None,
        on_row: Callable[[dict], None] | None = None, overwrite: bool = False,
        allow_large: bool = False) -> tuple[Path, dict]:
    """Run the configured arms into run_dir, calling on_row(row) after each evaluation.

    With `resume` (an interrupted run's folder, or its checkpoint folder), finished arms are taken
    from the checkpoint and an unfinished online loop continues from its last loop boundary; the whole
    checkpoint is read and checked before anything in the folder changes. Without it, a run_dir that
    already holds a run is refused unless `overwrite` (then that run's files are removed first);
    a run too large for the machine's memory is refused unless `allow_large` (arms/budget.py)."""
    check_runnable(cfg)
    budget.check_memory(cfg, allow_large)
    budget.check_actors(cfg)
    run_dir, loaded = _claim_run_dir(cfg, run_dir, None if resume is None else Path(resume), overwrite)
    print(f"[rrt-ray] run {cfg.run.name}: arms {', '.join(cfg.run.arms)}, results in {run_dir}"  # before heavy work
          + (" (resumed)" if resume is not None else ""), file=sys.stderr, flush=True)
    atomic_write(run_dir / "config.yaml", cfg.to_yaml())
    ckpt = _open_checkpoint(cfg, run_dir, loaded)
    finished = ckpt.finished() if loaded is not None else {}
    # arms.json keeps its keys sorted: the last finished arm is the last of run.arms that is in it
    last = next((finished[a] for a in reversed(cfg.run.arms) if a in finished), None)
    recorder = Recorder(run_dir, on_row=on_row)
    ctx = Context(cfg, recorder, show_progress(cfg))
    ctx.checkpoint = ckpt
    ctx.restart_events[:] = last["restart_events"] if last else []
    summary = _summary_head(cfg, ctx, _notes(cfg))
    t0 = time.perf_counter() - (last["run_wall_s"] if last else 0.0)  # a resumed run's clock goes on
    started_ray = _start_ray(cfg)
    try:
        diverged = _run_arms(ctx, run_dir, summary, finished, t0)
    finally:
        recorder.close()
        _stop_ray(started_ray)
    _close_summary(ctx, summary, diverged, t0)
    write_summary(run_dir, summary)
    if diverged is not None:
        raise diverged  # after the summary: everything already written stays, and says so
    return run_dir, summary


def _claim_run_dir(cfg: Config, run_dir: Path | None, resume: Path | None,
                   overwrite: bool) -> tuple[Path, checkpoint.Resumed | None]:
    """The run's folder, created, and the checkpoint it resumes from (None: a fresh run). A resume checks the
    whole checkpoint, then copies it in if it lives elsewhere; a fresh run refuses a folder holding a run,
    unless `overwrite` (that run's files are then removed)."""
    loaded = None
    if resume is not None:
        run_dir = Path(run_dir) if run_dir else (resume if (resume / checkpoint.DIR).is_dir() else resume.parent)
        loaded = checkpoint.prepare_resume(cfg, resume, run_dir)
    else:
        check_run_dir(run_dir, overwrite)
        if run_dir is not None and overwrite:
            clear_run(Path(run_dir))
    run_dir = Path(run_dir) if run_dir else new_run_dir(cfg.run.out_dir, cfg.run.name)
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir, loaded


def _open_checkpoint(cfg: Config, run_dir: Path, loaded: checkpoint.Resumed | None) -> checkpoint.RunCheckpoint:
    """The run's checkpoint folder: emptied for a fresh run (no older run's state may be resumed); on a resume,
    evaluations.csv is removed, to be rewritten from the checkpoint without the interrupted run's lost tail."""
    ckpt = checkpoint.RunCheckpoint(run_dir, loaded)
    if loaded is None:
        ckpt.clear(cfg)
    elif (run_dir / "evaluations.csv").exists():
        (run_dir / "evaluations.csv").unlink()
    return ckpt


def _notes(cfg: Config) -> list[str]:
    """What the reader of the results must know about how training differed from evaluation (also printed)."""
    notes = []
    if cfg.env.reward_shaping != "none":
        notes.append(f"training reward shaped ({cfg.env.reward_shaping}); evaluation uses standard rewards")
    if cfg.env.max_episode_steps is not None:
        notes.append(f"training time limit {cfg.env.max_episode_steps} steps; evaluation uses Gymnasium's own")
    for note in notes:
        print(f"[rrt-ray] note: {note}", file=sys.stderr)
    return notes


def _summary_head(cfg: Config, ctx: Context, notes: list[str]) -> dict:
    return {"name": cfg.run.name, "env": cfg.env.id, "seed": cfg.run.seed, "mode": cfg.run.mode,
            "solved_threshold": ctx.spec.solved_threshold, "eval_episodes": cfg.eval.episodes,
            "validation_episodes": cfg.eval.validation_episodes,
            "paper_style_seed": cfg.eval.paper_style_seed, "arms": {}, "notes": notes}


def _start_ray(cfg: Config) -> bool:
    """Ray for the explorer actors and learner.restarts' later learners (only when asked for); True if this run
    started it, and so stops it."""
    if cfg.explorer.num_actors == 0 and not learners_on_ray(cfg):
        return False
    from rrt_ray.distributed.ray_start import start_ray

    return start_ray()


def _stop_ray(started: bool) -> None:
    if started:
        import ray

        ray.shutdown()


def _run_arms(ctx: Context, run_dir: Path, summary: dict, finished: dict, t0: float) -> DivergenceError | None:
    """Every arm in run.arms order, each into summary["arms"]; the divergence that stopped the run, if one did."""
    arms = ctx.cfg.run.arms
    for i, arm in enumerate(arms):
        if arm in finished:  # resumed: this arm finished before the interruption
            _take_finished(ctx, arm, finished[arm], summary)
            continue
        try:
            _run_arm(ctx, run_dir, arm, summary, t0)
        except DivergenceError as err:  # learner.on_divergence stop: this arm ends here, and so does the run
            err.arm = arm
            left = f", arms not run: {', '.join(arms[i + 1:])}" if arms[i + 1:] else ""
            summary["notes"].append(f"{err}; the arm was stopped{left}")
            return err
    return None


def _take_finished(ctx: Context, arm: str, done: dict, summary: dict) -> None:
    """A resumed run's finished arm, from the checkpoint: its summary, policy file, rows and counters."""
    summary["arms"][arm] = done["summary"]
    ctx.checkpoint.restore_policy(done["summary"].get("policy_path"))  # the same file the arm wrote
    checkpoint.replay_rows(ctx.recorder, done["rows"])
    ctx.divergences[:] = done["divergences"]
    ctx.evaluator.env_steps = done["eval_env_steps"]
    print(f"[rrt-ray] {arm}: finished before the interruption (from the checkpoint)", file=sys.stderr)


def _run_arm(ctx: Context, run_dir: Path, arm: str, summary: dict, t0: float) -> None:
    """One arm: run it, then its summary entry, policy file, buffer and checkpoint entry."""
    runner = arm_runner(arm, ctx.cfg.run.mode)
    first_row = len(ctx.recorder.rows)  # every row the arm logs, of every phase, goes into its checkpoint
    result = runner(ctx)
    entry = summary["arms"][arm] = arm_summary(result, ctx.spec.solved_threshold)
    entry.update(_save_policy(run_dir, ctx, arm, result))
    saved = _save_buffers(run_dir, {arm: result.extra.get("buffer")})
    ctx.checkpoint.finish_arm(arm, entry, ctx.recorder.rows[first_row:], ctx.evaluator.env_steps,
                              ctx.restart_events, run_wall_s=time.perf_counter() - t0, divergences=ctx.divergences,
                              buffer_sha256=saved.get(arm), policy=entry["policy_path"])
    print(f"[rrt-ray] {arm}: eval {entry['eval_return_mean']:.1f} ± {entry['eval_return_std']:.1f}, "
          f"env steps {entry['env_steps']:,}", file=sys.stderr)


def _close_summary(ctx: Context, summary: dict, diverged: DivergenceError | None, t0: float) -> None:
    """The run's totals and how it ended: complete, or stopped by a divergence (warn-mode ones are notes)."""
    summary["notes"] += [f"{d['arm']}: diverged at update {d['update']}: {d['quantity']}={d['value']} "
                         f"(learner.on_divergence=warn: the arm went on)" for d in ctx.divergences]
    divergences = ctx.divergences + ([diverged.as_dict()] if diverged is not None else [])
    if divergences:
        summary["diverged"] = divergences
    summary["status"] = "diverged" if diverged is not None else "complete"
    summary["eval_env_steps"] = ctx.evaluator.env_steps
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    if ctx.cfg.explorer.num_actors > 0:
        summary["explorer/restarts"] = len(ctx.restart_events)
        print(f"[rrt-ray] explorer actor restarts: {len(ctx.restart_events)}", file=sys.stderr)


def _save_policy(run_dir: Path, ctx: Context, arm: str, result) -> dict:
    """The arm's selected snapshot (best validation mean; without validation seeds, its final one) as
    RUN/policies/<arm>.npz; the summary's policy_path is relative to the run folder."""
    from rrt_ray.evaluation.policy import DIR, mlp_q_file
    from rrt_ray.learner.network import input_affine

    phase = summary_phase(result)
    kept = ctx.take_kept(arm, phase)
    if kept is None:  # an arm whose rows did not pass through Context.evaluate or Context.keep
        return {"policy_path": None, "policy_selection": "none: the arm's weights did not reach the evaluator here"}
    selection = "validation" if ctx.cfg.eval.validation_episodes else "final (eval.validation_episodes 0)"
    affine = (input_affine(*ctx.obs_bounds, ctx.obs_dim) if ctx.cfg.network.input_norm == "obs_bounds"
              and not arm.startswith("rllib") else None)
    rel = Path(DIR) / f"{arm}.npz"
    mlp_q_file(run_dir / rel, weights=kept["weights"], cfg=ctx.cfg, obs_dim=ctx.obs_dim, n_actions=ctx.n_actions,
               arm=arm, row=kept["row"], selection=selection, input_affine=affine, forest=kept.get("forest"))
    return {"policy_path": rel.as_posix(), "policy_selection": selection}


def summary_phase(result) -> str | None:
    """The phase of the row the summary selects (the forest policy's or the network's), else the last row's."""
    from rrt_ray.evaluation.results import select_snapshot

    sel = select_snapshot(result.rows)
    return (sel or (result.rows[-1] if result.rows else {})).get("phase")


def _save_buffers(run_dir: Path, buffers: dict) -> dict[str, str]:
    """Each arm's training buffer (observations and actions) for coverage plots; returns each file's sha256."""
    out = run_dir / "buffers"
    out.mkdir(exist_ok=True)  # one file per arm, written as the arm finishes
    saved = {}
    for arm, t in buffers.items():
        if t is None:
            continue
        np.savez_compressed(out / f"{arm}.npz", **t.as_dict())
        saved[arm] = checkpoint.file_sha256(out / f"{arm}.npz")  # a resume and `rrt-ray report` check it
    return saved
