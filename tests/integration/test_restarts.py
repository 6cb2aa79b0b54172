"""learner.restarts: more fresh learners on the rrt arm's one forest, the validation seeds choosing among all
their rows; inline (one after another, no Ray) and on a real 2-CPU Ray (the second learner on a Ray task beside
the first), row for row the same."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from rrt_ray.arms.run import run
from rrt_ray.config import build_config
from rrt_ray.evaluation import policy as pol
from rrt_ray.evaluation.results import select_snapshot

TINY_RRT = {"run.arms": ["rrt"], "run.progress": False, "guide.pool_size": 0, "tree.metric": "euclidean_state",
            "tree.n_samples": 400, "tree.expand": "all", "network.hidden": [32], "learner.updates": 150,
            "learner.eval_every": 50, "learner.batch_size": 32, "learner.gamma": 0.99,
            "learner.target": "td_graph_bound", "learner.tree_leaf": "lower_bound", "eval.forest_policy": True,
            "eval.episodes": 5, "eval.validation_episodes": 5, "learner.parallel_restarts": False}


def _rows(run_dir):
    with open(run_dir / "evaluations.csv") as f:
        return list(csv.DictReader(f))


def _scores(rows):
    return [(r["phase"], r["updates"], r["eval/return_mean"], r["eval/val_return_mean"]) for r in rows]


def _without_clock(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("restarts")
    one = run(build_config({}, TINY_RRT), base / "one")
    two = run(build_config({}, {**TINY_RRT, "learner.restarts": 2}), base / "two")
    return one, two


def test_the_first_learner_is_the_runs_own_and_the_second_its_own(runs):
    (one_dir, one), (two_dir, two) = runs
    first, second = _rows(one_dir), _rows(two_dir)
    assert [r["phase"] for r in second] == [r["phase"] for r in first] + [
        {"fresh": "fresh.2", "forest": "forest.2"}[r["phase"]] for r in first]
    assert _scores(second[:len(first)]) == _scores(first)  # learner 1 unchanged by the restart after it
    restart = second[len(first):]
    assert [r["eval/return_mean"] for r in restart] != [r["eval/return_mean"] for r in first]  # its own weights
    # one forest: the same env steps, the final snapshot the first learner's
    assert two["arms"]["rrt"]["env_steps"] == one["arms"]["rrt"]["env_steps"]
    assert two["arms"]["rrt"]["eval_return_mean"] == one["arms"]["rrt"]["eval_return_mean"]


def test_the_validation_seeds_choose_among_every_learners_rows_and_the_policy_file_is_that_row(runs):
    _, (two_dir, two) = runs
    rows = _rows(two_dir)
    best = select_snapshot([{**r, "eval/val_return_mean": float(r["eval/val_return_mean"])} for r in rows])
    entry = two["arms"]["rrt"]
    assert entry["selected_phase"] == best["phase"] and entry["selected_updates"] == int(best["updates"])
    assert entry["selected_val_mean"] == pytest.approx(float(best["eval/val_return_mean"]))
    scores = pol.score_policy(pol.run_config(two_dir), pol.load_policy(two_dir, "rrt"))
    assert scores["eval/return_mean"] == entry["selected_eval_mean"]
    assert scores["eval/val_return_mean"] == entry["selected_val_mean"]


def test_the_later_learner_on_a_ray_task_gives_the_rows_and_policy_it_gives_inline(runs, ray_module, tmp_path):
    _, (two_dir, two) = runs
    cfg = build_config({}, {**TINY_RRT, "learner.restarts": 2, "learner.parallel_restarts": True})
    par_dir, par = run(cfg, tmp_path / "parallel")
    assert par["arms"]["rrt"]["restarts_on_ray"] and not two["arms"]["rrt"]["restarts_on_ray"]
    assert _without_clock(_rows(par_dir)) == _without_clock(_rows(two_dir))  # every column but the clock
    for key in ("selected_phase", "selected_updates", "selected_eval_mean", "selected_val_mean", "eval_return_mean"):
        assert par["arms"]["rrt"][key] == two["arms"]["rrt"][key]
    a, b = pol.load_policy(par_dir, "rrt"), pol.load_policy(two_dir, "rrt")
    assert pol.score_policy(pol.run_config(par_dir), a) == pol.score_policy(pol.run_config(two_dir), b)


@pytest.mark.ray
def test_a_tune_trial_gives_its_later_learner_a_bundle_and_the_same_rows(runs, ray_module, tmp_path):
    """In a sweep the later learner's task lands in the trial's placement group (one bundle more): it neither
    waits forever for a CPU nor changes a row."""
    import json

    from rrt_ray.tune.tuner import sweep

    _, (two_dir, _) = runs
    fixed = {k: v for k, v in TINY_RRT.items() if k not in ("run.arms", "run.progress", "learner.parallel_restarts")}
    (tmp_path / "base.yaml").write_text("{}\n")
    (tmp_path / "restarts.yaml").write_text(
        f"base: {tmp_path / 'base.yaml'}\narms: [rrt]\nseeds: [0]\ngrid: {{learner.restarts: [2]}}\n"
        f"set: {json.dumps(fixed)}\n")
    _, grid, errors = sweep(str(tmp_path / "restarts.yaml"), out_dir=str(tmp_path / "out"))
    assert errors == [] and len(grid) == 1
    trial = Path(grid[0].path) / "run"
    assert json.loads((trial / "summary.json").read_text())["arms"]["rrt"]["restarts_on_ray"]
    assert _without_clock(_rows(trial)) == _without_clock(_rows(two_dir))
