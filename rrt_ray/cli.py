"""Command line: `rrt-ray run | sweep | eval | report | configs | explain | demo`, and `rrt-ray --version`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rrt_ray.config import ConfigError, load_config, parse_override
from rrt_ray.errors import DivergenceError


def version() -> str:
    """The installed distribution's version; the package's own `__version__` when it is not installed."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("rrt-ray")
    except PackageNotFoundError:
        from rrt_ray import __version__

        return __version__


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rrt-ray", description="RRT-RL: tree-based sample collection for DQN, on Ray",
                                epilog="rrt-ray explain [SECTION[.FIELD]] says what every config field does; "
                                       "rrt-ray configs lists the shipped configs")
    p.add_argument("--version", action="version", version=f"rrt-ray {version()}")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the paper's protocol (and baselines) for one config")
    r.add_argument("config", nargs="?",
                   help="YAML config, or a shipped config's name (e.g. cartpole_quick, best/cartpole; see `rrt-ray configs`)")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set tree.rollout_k=10 (repeatable)")
    r.add_argument("--out", help="results folder (default: <run.out_dir>/<run.name>-<timestamp>)")
    r.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint (no CONFIG, no --out)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the run already in --out (by default a folder holding a run is refused)")
    r.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    r.add_argument("--allow-large", action="store_true",
                   help="run even when the run's estimated peak memory exceeds the memory available")
    s = sub.add_parser("sweep", help="run a sweep file's trials with Ray Tune")
    s.add_argument("sweep", help="sweep YAML, or a shipped sweep's name (e.g. quick_k; see `rrt-ray configs`)")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override applied to every trial (repeatable)")
    s.add_argument("--out", help="Tune storage folder (default: the sweep's out_dir, results/sweeps)")
    resuming = s.add_mutually_exclusive_group()
    resuming.add_argument("--resume", action="store_true", help="continue an interrupted sweep of the same name")
    resuming.add_argument("--auto-resume", action="store_true",
                       help="continue the sweep of the same name if there is one, else start it (one command for a "
                            "first `ray job submit` and its resubmission)")
    s.add_argument("--no-report", action="store_true", help="skip writing the report after the sweep")
    ev = sub.add_parser("eval", help="score a run's saved policy again with its evaluator (and render an episode)")
    ev.add_argument("run_dir", metavar="RUN_DIR", help="a finished run folder (it holds policies/ and summary.json)")
    ev.add_argument("--arm", help="the arm whose policy to score (default: every arm that saved one)")
    ev.add_argument("--episodes", type=int, metavar="N", help="test episodes (default: the run's eval.episodes)")
    ev.add_argument("--seed-base", type=int, metavar="S", help="first test seed (default: the run's eval.seed_base)")
    ev.add_argument("--render", metavar="OUT", help="draw one greedy episode from the first test seed: "
                                                    "OUT.png (a strip of frames) or OUT.mp4 (needs moviepy)")
    ev.add_argument("--json", action="store_true", help="print the scores as JSON")
    rep = sub.add_parser("report", help="tables and plots from a run or sweep folder")
    rep.add_argument("dir", help="a run folder or a Tune experiment folder")
    rep.add_argument("--out", help="where to write (default: DIR/report)")
    sub.add_parser("configs", help="list the shipped configs and sweeps by name")
    ex = sub.add_parser("explain", help="every config field: its type, default, allowed values and what it does")
    ex.add_argument("target", nargs="?", metavar="SECTION[.FIELD]",
                    help="one section (e.g. tree) or one field (e.g. tree.rollout_k); none = every section's fields")
    ex.add_argument("--markdown", action="store_true", help="every field as Markdown tables (docs/configuration.md)")
    d = sub.add_parser("demo", help="the best recipe beside the paper's quick protocol and dqn on CartPole, "
                                    "one table (make demo)")
    d.add_argument("demo", nargs="?", default="demo", help="a demo file, or a shipped one's name (default: demo)")
    d.add_argument("--out", help="results folder (default: <out_dir>/<name>-<timestamp>)")
    return p


class Terminated(KeyboardInterrupt):
    """SIGTERM (a scheduler, `ray job stop`, Kubernetes): unwinds like Ctrl-C, so the same cleanup and hint run."""


def _on_sigterm(signum, frame):
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    import signal

    args = _parser().parse_args(argv)
    args.continue_with = lambda: ""  # after Ctrl-C: "; continue with: <command>", once there is one
    if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
        signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        commands = {"run": _run, "sweep": _sweep, "eval": _eval, "report": _report, "configs": _configs,
                    "explain": _explain, "demo": _demo}
        return commands[args.command](args)
    except ConfigError as err:
        print(f"rrt-ray: error: {err}", file=sys.stderr)
        raise SystemExit(2)
    except DivergenceError as err:
        print(f"rrt-ray: error: {err}; the run was stopped, its summary says so (lower learner.lr, or "
              f"learner.on_divergence=warn to go on)", file=sys.stderr)
        raise SystemExit(1)
    except KeyboardInterrupt as err:
        terminated = isinstance(err, Terminated)
        print(f"rrt-ray: {'terminated (SIGTERM)' if terminated else 'interrupted'}{args.continue_with()}",
              file=sys.stderr)
        raise SystemExit(143 if terminated else 130)
    except OSError as err:  # a folder that cannot be written, a full disk: one line, not a traceback
        where = f" ({err.filename})" if getattr(err, "filename", None) else ""
        out = getattr(args, "out", None)
        inside = out and err.filename and os.path.abspath(str(err.filename)).startswith(os.path.abspath(out))
        flag = f"--out {out!r}: " if inside else ""
        print(f"rrt-ray: error: {flag}{err.strerror or err}{where}", file=sys.stderr)
        raise SystemExit(2)


def _run(args) -> int:
    from pathlib import Path

    if args.out is not None and not args.out.strip():
        raise ConfigError(f"--out {args.out!r}: give a folder name (or leave --out out: "
                          f"<run.out_dir>/<run.name>-<timestamp>)")
    if args.resume:
        given = [name for name, on in (("CONFIG", args.config), ("--out", args.out), ("--overwrite", args.overwrite))
                 if on]
        if given:
            raise ConfigError(f"--resume {args.resume!r}: {' and '.join(given)} cannot be given with --resume "
                              f"(a resume continues with the run's own config.yaml, in its own folder)")
        run_dir = _resume_folder(args.resume)
        saved = run_dir / "config.yaml"
        try:
            cfg = load_config(saved, args.overrides, saved_run=True)
        except ConfigError as err:  # a torn run config: say which file, so it can be restored
            raise ConfigError(str(err) if str(saved) in str(err) else f"--resume {args.resume!r}: {saved}: {err}") \
                from None
    else:
        if not args.config:
            raise ConfigError("config: give a YAML config (or --resume DIR)")
        cfg = load_config(args.config, args.overrides)
        run_dir = Path(args.out) if args.out else None
    from rrt_ray.arms.budget import check_actors, check_memory, check_writable
    from rrt_ray.arms.run import check_run_dir, check_runnable, run  # late: torch, after the config checks
    from rrt_ray.evaluation.results import new_run_dir

    check_runnable(cfg)
    if args.print_config:
        if cfg.run.env_steps is not None:
            from rrt_ray.config import BUDGET_RULE

            print(f"# sizes derived from the budget: {BUDGET_RULE}")
        if cfg._grid_overlay:
            keys = ", ".join(f"{k}={v}" for k, v in cfg._grid_overlay.items())
            print(f"# applied for a grid observation (run.on_grid_observation): {keys}")
        print(cfg.to_yaml(), end="")
        return 0
    check_memory(cfg, args.allow_large)  # before anything is written or allocated
    check_actors(cfg)
    if args.resume:
        check_writable(run_dir, "--resume")
    else:
        check_run_dir(run_dir, args.overwrite)  # before anything is written
        check_writable(run_dir or Path(cfg.run.out_dir), "--out" if run_dir else "run.out_dir")
        run_dir = run_dir or new_run_dir(cfg.run.out_dir, cfg.run.name)
    args.continue_with = _resume_hint(run_dir)
    run_dir, summary = run(cfg, run_dir, resume=run_dir if args.resume else None, overwrite=args.overwrite,
                           allow_large=args.allow_large)
    print((run_dir / "summary.md").read_text())
    print(f"results: {run_dir}")
    return 0


def _resume_folder(given: str):
    """The run folder `--resume` names, with a checkpoint in it (RUN/checkpoint itself resolves to RUN)."""
    from pathlib import Path

    from rrt_ray.runs.checkpoint import DIR, check_run_config

    path = Path(given)
    if not path.is_dir():
        raise ConfigError(f"--resume {given!r}: no such folder")
    if path.name == DIR and (path.parent / "config.yaml").is_file() and (path.parent / DIR).resolve() == path.resolve():
        print(f"[rrt-ray] --resume {given}: a run's checkpoint folder; resuming its run folder {path.parent}",
              file=sys.stderr)
        path = path.parent  # never a run nested inside the checkpoint
    if not (path / "config.yaml").is_file():
        raise ConfigError(f"--resume {given!r}: no config.yaml there (not a run folder)")
    if not (path / DIR / "config.yaml").is_file():
        if (path / "arms.json").is_file() or any(path.glob("*.npz")):
            raise ConfigError(f"--resume {given!r}: a checkpoint folder outside its run folder; give the run "
                              f"folder that holds it as {DIR}/")
        raise ConfigError(f"--resume {given!r}: no checkpoint here ({DIR}/config.yaml is missing; a run writes it "
                          f"as it starts): nothing to resume; start a new run with CONFIG --out")
    check_run_config(path)
    return path


def _resume_hint(run_dir):
    """After Ctrl-C: the exact command that continues the run, or why there is nothing to continue yet."""
    import shlex
    from pathlib import Path

    def hint() -> str:
        if (Path(run_dir) / "checkpoint" / "config.yaml").is_file():
            return f"; continue with: rrt-ray run --resume {shlex.quote(str(run_dir))}"
        return (f"; nothing to resume in {run_dir} yet (interrupted before its checkpoint was written): "
                f"start it again with --overwrite")

    return hint


def _sweep(args) -> int:
    import shlex

    from rrt_ray.tune.tuner import diverged, sweep, trial_count, unfinished

    overrides = dict(parse_override(o) for o in args.overrides)
    again = ["rrt-ray", "sweep", args.sweep, *[a for o in args.overrides for a in ("--set", o)]]
    again += ["--out", args.out] if args.out else []
    again += ["--no-report"] if args.no_report else []
    resume = shlex.join([*again, "--resume"])
    args.continue_with = lambda: f"; continue with: {resume}"
    experiment, grid, errors = sweep(args.sweep, overrides, resume="auto" if args.auto_resume else args.resume,
                                     out_dir=args.out)
    left = unfinished(grid, trial_count(args.sweep, overrides))
    if left:  # Tune caught the Ctrl-C itself, saved the experiment and returned
        print(f"rrt-ray: interrupted with {left} trial(s) unfinished; continue with: {resume}", file=sys.stderr)
        return 130
    if not args.no_report:
        from rrt_ray.report import tables

        out = tables.main(experiment)
        print((out / "report.md").read_text())
        print(f"report: {out}")
    print(f"experiment: {experiment}")
    stopped = diverged(grid)
    if errors or stopped:
        if errors:
            print(f"rrt-ray: {len(errors)} trial(s) failed; see {experiment}", file=sys.stderr)
        if stopped:
            print(f"rrt-ray: {len(stopped)} trial(s) diverged and stopped (learner.on_divergence=stop), their "
                  f"summaries say where: {', '.join(Path(p).name for p in stopped)}", file=sys.stderr)
        return 1
    return 0


def _eval(args) -> int:
    from rrt_ray.evaluation.policy import eval_run

    return eval_run(Path(args.run_dir), arm=args.arm, episodes=args.episodes, seed_base=args.seed_base,
                    render_to=args.render, as_json=args.json)


def _report(args) -> int:
    from rrt_ray.report import tables

    out = tables.main(args.dir, out=args.out)
    print((out / "report.md").read_text())
    print(f"report: {out}")
    return 0


def _configs(args) -> int:
    from rrt_ray.config import CONFIGS_DIR, shipped_configs

    names = shipped_configs()
    if not names:
        raise ConfigError(f"configs: no shipped configs found in {CONFIGS_DIR} (a broken install?)")
    width = max(len(n) for n in names)
    lines = [f"shipped configs ({CONFIGS_DIR.resolve()}); run one by name: rrt-ray run NAME, rrt-ray sweep NAME"]
    lines += [f"  {name:<{width}}  {_first_comment(path)}" for name, path in names.items()]
    try:
        print("\n".join(lines), flush=True)
    except BrokenPipeError:  # `rrt-ray configs | head`: the reader has what it wanted
        sys.stdout = None
    return 0


def _explain(args) -> int:
    from rrt_ray.report import explain

    if args.markdown and args.target:
        raise ConfigError(f"explain --markdown: prints every section; give no SECTION[.FIELD] (got {args.target!r})")
    out = explain.markdown() if args.markdown else explain.text(args.target)
    try:
        print(out, flush=True)
    except BrokenPipeError:  # `rrt-ray explain | head`
        sys.stdout = None
    return 0


def _demo(args) -> int:
    from rrt_ray.arms.demo import load_demo, run_demo

    folder, _ = run_demo(load_demo(args.demo), Path(args.out) if args.out else None)
    print((folder / "demo.md").read_text(), end="")
    return 0


def _first_comment(path, limit: int = 100) -> str:
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            text = line.lstrip("#").strip()
            return text if len(text) <= limit else text[: limit - 3] + "..."
        if line.strip():
            break
    return ""


if __name__ == "__main__":
    sys.exit(main())
