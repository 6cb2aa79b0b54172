"""Sweep files: which arms, seeds and config values to run as Tune trials (data, not code).

    base: configs/cartpole_quick.yaml      # the config every trial starts from
    arms: [rrt, fixed_buffer, dqn, rllib_dqn]
    seeds: [0, 1]                          # a grid axis like any other
    grid: {tree.rollout_k: [1, 5, 20]}     # dotted config keys -> values (a full grid)
    search: {learner.lr: {loguniform: [1.0e-4, 1.0e-2]}}   # optional random search, num_samples draws
    set: {eval.episodes: 20}               # fixed overrides for every trial

`tree.*` axes (except the budget tree.n_samples) only multiply the arms that grow a tree (rrt,
rrt_online, rllib_rrt); the other arms
run once per seed and grid point of the remaining axes.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any, Literal, Optional

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from rrt_ray.config import ConfigError, _format_error, build_config, resolve_config

SweepArm = Literal["rrt", "rrt_online", "fixed_buffer", "dqn", "rllib_dqn", "rllib_rrt"]
TREE_ARMS = {"rrt", "rrt_online", "rllib_rrt"}
DISTRIBUTIONS = ("choice", "uniform", "loguniform", "randint")


class SweepConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    base: str
    """config every trial starts from (relative to the sweep file's folder or the working directory, or a shipped
    config's name)"""
    name: Optional[str] = None
    """experiment name; default: the sweep file's stem"""
    arms: list[SweepArm] = Field(min_length=1)
    seeds: list[int] = Field(default_factory=lambda: [0], min_length=1)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    search: dict[str, dict[str, list[Any]]] = Field(default_factory=dict)
    num_samples: int = Field(default=1, ge=1)
    set: dict[str, Any] = Field(default_factory=dict)
    out_dir: str = "results/sweeps"
    max_concurrent_trials: int = Field(default=1, ge=1)
    """trials at a time; 1 on a 2-core machine keeps timings comparable and never deadlocks"""
    max_failures: int = Field(default=2, ge=0)
    """a trial whose process dies is retried from its last checkpoint this many times"""

    @field_validator("grid")
    @classmethod
    def _non_empty(cls, grid):
        for key, values in grid.items():
            if not values:
                raise ValueError(f"grid.{key}=[]: give at least one value")
        return grid

    @field_validator("search")
    @classmethod
    def _known_distributions(cls, search):
        for key, spec in search.items():
            if len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
                raise ValueError(f"search.{key}={spec!r}: one of {', '.join(DISTRIBUTIONS)} with its arguments")
        return search


def resolve_base(sweep_path: Path, base: str) -> Path:
    for candidate in (sweep_path.parent / base, Path(base)):
        if candidate.is_file():
            return candidate.resolve()
    try:
        return resolve_config(base).resolve()  # a shipped config's name
    except ConfigError:
        raise ConfigError(f"base={base!r}: config file not found (looked beside {sweep_path}, in the working "
                          f"directory and among the shipped configs)") from None


def load_sweep(path: str | Path, overrides: dict[str, Any] | None = None) -> tuple[SweepConfig, dict, list[dict]]:
    """Validate a sweep file; return it, the base config data, and the expanded trial list."""
    path = resolve_config(path, kind="sweep")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ConfigError(f"sweep: {path} must hold a mapping")
    try:
        sweep = SweepConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_error_sweep(err)) from None
    base_path = resolve_base(path, sweep.base)
    base = yaml.safe_load(base_path.read_text()) or {}
    fixed = {**sweep.set, **(overrides or {})}
    trials = expand(sweep)
    for trial in trials:  # every trial's config must validate before anything runs
        try:
            build_config(base, {**fixed, **trial_overrides(trial)})
        except ConfigError as err:
            raise ConfigError(f"sweep trial {trial_name(trial)}: {err}") from None
    for key, spec in sweep.search.items():
        kind, args = next(iter(spec.items()))
        probe = args if kind == "choice" else args[:1]
        for value in probe:
            try:
                build_config(base, {**fixed, key: value})
            except ConfigError as err:
                raise ConfigError(f"search.{key}: {err}") from None
    return sweep, {"base": base, "fixed": fixed, "base_path": str(base_path)}, trials


def _format_error_sweep(err: ValidationError) -> str:
    e = err.errors()[0]
    field = ".".join(str(p) for p in e["loc"])
    if e["type"] == "extra_forbidden":
        return f"{field}: unknown sweep key (allowed: {', '.join(sorted(SweepConfig.model_fields))})"
    if e["type"] == "literal_error":
        return f"{field}={e.get('input')!r}: unknown arm (allowed: {', '.join(SweepArm.__args__)})"
    return _format_error(err).replace("config", "sweep", 1) if not field else f"{field}={e.get('input')!r}: {e['msg'].removeprefix('Value error, ')}"


def expand(sweep: SweepConfig) -> list[dict]:
    """One dict per trial: arm, seed and the grid point (tree axes only for tree arms)."""
    trials = []
    for arm in sweep.arms:
        axes = {k: v for k, v in sweep.grid.items() if arm in TREE_ARMS or not _tree_only(k)}
        keys = list(axes)
        for seed in sweep.seeds:
            for values in itertools.product(*(axes[k] for k in keys)):
                trials.append({"arm": arm, "seed": seed, **dict(zip(keys, values))})
    return trials


def trial_overrides(trial: dict) -> dict[str, Any]:
    """Config overrides for one trial (the arm becomes run.arms / run.mode)."""
    arm = trial["arm"]
    out = {k: v for k, v in trial.items() if k not in ("arm", "seed")}
    out["run.seed"] = trial["seed"]
    if arm == "rrt_online":
        out.update({"run.arms": ["rrt"], "run.mode": "online"})
    else:
        out.update({"run.arms": [arm], "run.mode": "paper"})
    return out


def trial_name(trial: dict) -> str:
    return ",".join(f"{k.split('.')[-1]}={v}" for k, v in trial.items())


def _tree_only(key: str) -> bool:
    # tree.n_samples is the sample budget, which the baselines follow too (their sizes default to it)
    return key.startswith("tree.") and key != "tree.n_samples"
