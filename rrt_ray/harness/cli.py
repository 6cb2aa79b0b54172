"""Command line: `rrt-ray run CONFIG [--set key=value ...]`."""

from __future__ import annotations

import argparse
import sys

from rrt_ray.config import ConfigError, load_config


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rrt-ray", description="RRT-RL: tree-based sample collection for DQN, on Ray")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the paper's protocol (and baselines) for one config")
    r.add_argument("config", help="YAML config, e.g. configs/cartpole_quick.yaml")
    r.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set tree.rollout_k=10 (repeatable)")
    r.add_argument("--out", help="results folder (default: <run.out_dir>/<run.name>-<timestamp>)")
    r.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command == "run":
            return _run(args)
    except ConfigError as err:
        print(f"rrt-ray: error: {err}", file=sys.stderr)
        raise SystemExit(2)
    return 0


def _run(args) -> int:
    from rrt_ray.harness.run import check_runnable, run

    cfg = load_config(args.config, args.overrides)
    check_runnable(cfg)
    if args.print_config:
        print(cfg.to_yaml(), end="")
        return 0
    run_dir, summary = run(cfg, args.out)
    print((run_dir / "summary.md").read_text())
    print(f"results: {run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
