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

import importlib.util
import itertools
from pathlib import Path
from typing import Any, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from rrt_ray.config import ConfigError, _format_error, build_config, read_yaml, resolve_config

SweepArm = Literal["rrt", "rrt_online", "fixed_buffer", "dqn", "rllib_dqn", "rllib_rrt", "sb3_dqn"]
TREE_ARMS = {"rrt", "rrt_online", "rllib_rrt"}
DISTRIBUTIONS = ("choice", "uniform", "loguniform", "randint")
OWN_AXES = {"run.seed": "seeds", "run.arms": "arms", "run.mode": "arms (rrt_online is the online mode)"}
"""config keys a trial sets from its own axis: a grid, search or set on them would be silently overridden"""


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

    @field_validator("arms", "seeds")
    @classmethod
    def _distinct(cls, values, info):
        twice = sorted({str(v) for v in values if values.count(v) > 1})
        if twice:
            raise ValueError(f"{info.field_name}={values!r}: each at most once ({', '.join(twice)} given twice)")
        return values

    @field_validator("grid", "search", "set")
    @classmethod
    def _not_an_own_axis(cls, keys, info):
        for key in keys:
            if key in OWN_AXES:
                raise ValueError(f"{info.field_name}.{key}: set per trial from the sweep's {OWN_AXES[key]} "
                                 f"(a {info.field_name} on it would be silently overridden)")
        return keys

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
            kind, args = next(iter(spec.items()))
            problem = _search_args_problem(kind, args)
            if problem:
                raise ValueError(f"search.{key}={spec!r}: {problem}")
        return search


def _search_args_problem(kind: str, args: list) -> str | None:
    """What is wrong with a search distribution's arguments (None if nothing): Tune would fail after Ray started."""
    if kind == "choice":
        return None if args else "choice needs at least one value"
    if len(args) != 2:
        return f"{kind} needs exactly two arguments [low, high], got {len(args)}"
    if kind == "randint":
        if not all(isinstance(a, int) and not isinstance(a, bool) for a in args):
            return "randint needs two integers [low, high)"
    elif not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
        return f"{kind} needs two numbers (write floats as 1.0e-4: YAML reads 1e-4 as a string)"
    low, high = args
    if not low < high:
        return f"{kind} needs low < high"
    if kind == "loguniform" and low <= 0:
        return "loguniform needs 0 < low < high"
    return None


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
    data = read_yaml(path, "sweep")
    if data is None:
        raise ConfigError(f"sweep: {path} is empty (give at least base and arms)")
    if not isinstance(data, dict):
        raise ConfigError(f"sweep: {path} must hold a mapping")
    for key in overrides or {}:
        if key in OWN_AXES:
            raise ConfigError(f"--set {key}: set per trial from the sweep's {OWN_AXES[key]} (it would be silently "
                              f"overridden)")
    try:
        sweep = SweepConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_error_sweep(err)) from None
    if "sb3_dqn" in sweep.arms and importlib.util.find_spec("stable_baselines3") is None:
        raise ConfigError(f"arms={sweep.arms!r}: sb3_dqn needs Stable-Baselines3: "
                          'pip install "stable-baselines3>=2.3" (a core dependency of rrt-ray: the install is incomplete)')
    base_path = resolve_base(path, sweep.base)
    base = read_yaml(base_path, "base")
    if base is None:
        raise ConfigError(f"base: {base_path} is empty (give the sections to set; an explicit `{{}}` runs every default)")
    if not isinstance(base, dict):
        raise ConfigError(f"base: {base_path} must hold a mapping of sections, got {type(base).__name__}")
    fixed = {**sweep.set, **(overrides or {})}
    for key in sorted(set(sweep.grid) & set(sweep.search)):
        raise ConfigError(f"{key}: both in grid and in search (a trial would silently take the search value); "
                          f"give it one of them")
    for key in sorted(set(fixed) & (set(sweep.grid) | set(sweep.search))):
        where = "--set" if key in (overrides or {}) else "set"
        axis = "grid" if key in sweep.grid else "search"
        raise ConfigError(f"{where} {key}: is also a {axis} axis (the {axis} value would silently win); "
                          f"give it one of them")
    trials = expand(sweep)
    for trial in trials:  # every trial's config must validate before anything runs
        try:
            build_config(base, {**fixed, **trial_overrides(trial)})
        except ConfigError as err:
            raise ConfigError(f"sweep trial {trial_name(trial)}: {err}") from None
    for key, values in sweep.grid.items():  # every value, also of axes that no trial of these arms uses
        for value in values:
            try:
                build_config(base, {**fixed, key: value})
            except ConfigError as err:
                raise ConfigError(f"grid.{key}: {err}") from None
    for key, spec in sweep.search.items():
        kind, args = next(iter(spec.items()))
        probe = args if kind != "randint" else [args[0], args[1] - 1]  # every choice, both ends of a range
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
    if e["type"] == "value_error" and field:
        msg = e["msg"].removeprefix("Value error, ")
        if msg.startswith(field):
            return msg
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
