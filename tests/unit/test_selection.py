"""Selection apart from testing: snapshots are picked on validation seeds and reported on test seeds.

The rows are hand-made; each expected figure is read off them by eye.
"""

import math

import numpy as np
import pytest
import torch

from rrt_ray.arms.context import ArmResult, arm_summary
from rrt_ray.config import ConfigError, EnvConfig, EvalConfig, build_config
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.evaluation.results import select_snapshot, selection_figures, updates_to_solve
from rrt_ray.learner import QNetwork


def row(updates, test, val, test_std=1.0):
    return {"updates": updates, "eval/return_mean": test, "eval/return_std": test_std,
            "eval/val_return_mean": val, "eval/paper_style_return": test}


# test mean peaks at 200 (480); validation peaks at 300 and 400 (470, tied, and their neighbours tie too: 460);
# validation first reaches 475 never,
# 460 first at 100
ROWS = [row(0, 20, 25), row(100, 300, 460, 9.0), row(200, 480, 450), row(300, 410, 470, 7.0), row(400, 430, 470),
        row(500, 400, 450)]


def test_selected_row_is_the_best_validation_mean_earliest_tie():
    sel = select_snapshot(ROWS)
    assert sel is ROWS[3]  # 300 and 400 tie at 470, and so do their neighbours: the earliest; not 200, the best test
    f = selection_figures(ROWS, threshold=475)
    assert (f["selected_updates"], f["selected_eval_mean"], f["selected_eval_std"]) == (300, 410.0, 7.0)
    assert f["selected_val_mean"] == 470.0
    assert f["selected_eval_mean"] != max(r["eval/return_mean"] for r in ROWS)


def test_a_tie_goes_to_the_row_whose_neighbours_score_best_then_the_earliest():
    # a ceiling reached four times: at 100 between 400 and 300 (a swing), at 300 beside 490, at 500 and 600
    vals = [400, 500, 300, 500, 490, 500, 500, 480]
    rows = [{**row(100 * i, 0, v), "phase": "fresh"} for i, v in enumerate(vals)]
    assert select_snapshot(rows) is rows[5]  # neighbours 490, 500 (495) beat 500, 480 (490), 300, 490 and 400, 300
    assert select_snapshot(rows[:7]) is rows[6]  # the last row's one neighbour is all it has: 500
    # neighbours are the row's own phase's: rows of another phase between them do not count
    mixed = [r for pair in zip(rows, [{**row(r["updates"], 0, 500), "phase": "forest"} for r in rows]) for r in pair]
    assert select_snapshot(mixed) is mixed[1]  # forest: all 500, equal neighbours, so the earliest
    flat = [{**row(100 * i, 0, 500), "phase": "fresh"} for i in range(4)]
    assert select_snapshot(flat) is flat[0]


@pytest.mark.parametrize("seed", range(40))
def test_the_streamed_keeper_holds_the_row_select_snapshot_picks(seed):
    """Context's per-phase SnapshotKeeper, fed row by row (and through its checkpoint state midway), holds the
    row select_snapshot picks."""
    from rrt_ray.evaluation.results import SnapshotKeeper

    rng = np.random.default_rng(seed)
    rows = [{**row(10 * i, float(i), float(rng.integers(0, 4))), "phase": str(rng.choice(["a", "b"]))}
            for i in range(int(rng.integers(1, 15)))]
    keepers: dict = {}
    cut = int(rng.integers(0, len(rows) + 1))
    for i, r in enumerate(rows):
        if i == cut:  # a checkpoint: rebuilt from its plain state
            keepers = {k: SnapshotKeeper(kp.vals, kp.best, kp.tail) for k, kp in keepers.items()}
        keepers.setdefault(r["phase"], SnapshotKeeper()).add(r, i)
    best = select_snapshot(rows)
    picked = keepers[best["phase"]].result()
    assert picked == (best, rows.index(best))


def test_solve_is_on_validation_and_reports_that_rows_test_mean():
    # test reaches 475 at 200, but validation never does
    f = selection_figures(ROWS, threshold=475)
    assert f["updates_to_solve"] is None and f["solve_test_mean"] is None
    # at 455 validation first reaches it at 100, where the test mean is 300 (test would say 200)
    f = selection_figures(ROWS, threshold=455)
    assert (f["updates_to_solve"], f["solve_test_mean"]) == (100, 300.0)
    assert updates_to_solve(ROWS, 455) == 100
    assert selection_figures(ROWS, threshold=None)["updates_to_solve"] is None


def test_no_validation_no_selection():
    rows = [{k: v for k, v in r.items() if k != "eval/val_return_mean"} for r in ROWS]
    assert select_snapshot(rows) is None
    assert set(selection_figures(rows, 100).values()) == {None}  # never falls back to the test seeds
    nan_rows = [{**r, "eval/val_return_mean": math.nan} for r in ROWS]  # a CSV column left empty
    assert set(selection_figures(nan_rows, 100).values()) == {None}


def test_arm_summary_reports_the_selected_rows_test_scores():
    s = arm_summary(ArmResult(rows=ROWS, env_steps_by_phase={"tree": 10}, updates=400), threshold=455)
    assert (s["eval_return_mean"], s["eval_return_std"]) == (400, 1.0)  # the final snapshot, test seeds
    assert (s["selected_eval_mean"], s["selected_eval_std"], s["selected_updates"]) == (410.0, 7.0, 300)
    assert (s["updates_to_solve"], s["solve_test_mean"]) == (100, 300.0)
    assert not any("best" in k and k != "paper_style_best" for k in s)  # no max over test seeds as a result


def test_time_to_solve_counts_the_arms_time_before_its_rows_clock_started():
    """An offline learner's rows time its training; the forest was grown before: the solve time includes it."""
    rows = [{**r, "wall_s": 10.0 * i, "env_steps": 500 * (i + 1)} for i, r in enumerate(ROWS)]
    s = arm_summary(ArmResult(rows=rows, env_steps_by_phase={"tree": 10}, updates=400, wall_s=100.0 + 10 * (len(ROWS) - 1)),
                    threshold=455)
    solved = next(i for i, r in enumerate(ROWS) if r["updates"] == 100)
    assert s["solve_wall_s"] == 100.0 + 10.0 * solved and s["solve_env_steps"] == 500 * (solved + 1)
    assert arm_summary(ArmResult(rows=rows, env_steps_by_phase={}, updates=400, wall_s=1.0),
                       threshold=10_000)["solve_wall_s"] is None


@pytest.mark.parametrize("overrides, message", [
    ({"eval.validation_seed_base": 1_000_050},
     r"^eval.validation_seed_base=1000050: validation seeds 1000050..1000099 overlap the test seeds "
     r"1000000..1000099; must be >= 1000100$"),
    ({"eval.validation_seed_base": 999_999, "eval.validation_episodes": 1},
     r"^eval.validation_seed_base=999999: must be >= eval.seed_base=1000000 \(training resets draw seeds below"),
    ({"eval.seed_base": 2_000_001}, r"^eval.validation_seed_base=2000000: must be >= eval.seed_base=2000001"),
    ({"eval.seed_base": 1_999_990, "eval.episodes": 20},
     r"^eval.validation_seed_base=2000000: validation seeds .* overlap the test seeds 1999990..2000009"),
    ({"eval.validation_episodes": -1}, r"^eval.validation_episodes=-1: Input should be greater than or equal to 0$"),
])
def test_validation_seeds_must_be_disjoint_from_test_and_training(overrides, message):
    with pytest.raises(ConfigError, match=message) as err:
        build_config({}, overrides)
    assert "\n" not in str(err.value)


def test_validation_seed_range_edges_allowed():
    assert build_config({}, {"eval.validation_seed_base": 1_000_100}).eval.validation_seed_base == 1_000_100
    # no validation set: its base is not checked
    assert build_config({}, {"eval.validation_episodes": 0, "eval.validation_seed_base": 0}).eval.validation_episodes == 0


def test_evaluator_scores_disjoint_validation_seeds_in_one_call():
    torch.manual_seed(0)
    weights = QNetwork(4, 2, [16]).get_weights()  # a random-weights greedy policy
    ev = Evaluator(env_cfg=EnvConfig(id="CartPole-v1"), eval_cfg=EvalConfig(episodes=20, validation_episodes=20))
    assert ev.val_seeds == list(range(2_000_000, 2_000_020)) and not set(ev.seeds) & set(ev.val_seeds)
    out = ev(weights)
    assert out["eval/episodes"] == 20 and out["eval/val_episodes"] == 20
    assert out["eval/val_return_mean"] != out["eval/return_mean"]  # other start states, other returns
    # CartPole pays 1 per step: the env steps counted are both sets' returns plus the paper_style episode
    steps = 20 * (out["eval/return_mean"] + out["eval/val_return_mean"]) + out["eval/paper_style_return"]
    assert ev.env_steps == pytest.approx(steps)
    # the test figures are those of the test seeds alone, as before validation existed
    alone = Evaluator(env_cfg=EnvConfig(id="CartPole-v1"), eval_cfg=EvalConfig(episodes=20, validation_episodes=0))
    plain = alone(weights)
    assert "eval/val_return_mean" not in plain
    assert {k: plain[k] for k in plain} == {k: out[k] for k in plain}
    assert np.isfinite(out["eval/val_return_std"])
