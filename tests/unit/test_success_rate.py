"""eval/success_rate: the share of test episodes that reached the goal (terminated where termination is the goal,
lasted to the time limit where it is a failure), beside the return; the selected snapshot reports its own."""

import numpy as np

from rrt_ray.config import EnvConfig, EvalConfig
from rrt_ray.evaluation.evaluate import Evaluator
from rrt_ray.evaluation.results import CSV_COLUMNS, selection_figures

UP, RIGHT, DOWN, LEFT = range(4)


def keydoor_policy() -> dict:
    """A linear Q on SparseKeyDoor's one-hot observation (row 9, column 21, key) that solves every start:
    up, then left to the key; down to row 9, right through the door to column 21; up to the goal."""
    w = np.zeros((4, 31), np.float32)
    w[UP, 1:9] = 1.0  # rows 2..9 without the key: up
    w[LEFT, 0] = 1.0  # row 1: left, to the key in (1, 1)
    w[DOWN, 8] = -10.0  # never down on row 9
    w[DOWN, 30], w[RIGHT, 30] = 5.0, 3.0  # with the key: down, and right along row 9
    w[UP, 9 + 20] = 20.0  # column 21: up to the goal
    return {"net.0.weight": w, "net.0.bias": np.zeros(4, np.float32)}


def constant(obs_dim: int, n_actions: int, action: int) -> dict:
    bias = np.zeros(n_actions, np.float32)
    bias[action] = 1.0
    return {"net.0.weight": np.zeros((n_actions, obs_dim), np.float32), "net.0.bias": bias}


def test_success_rate_counts_goal_terminations():
    ev = Evaluator(env_cfg=EnvConfig(id="SparseKeyDoor-v0"), eval_cfg=EvalConfig(episodes=6, validation_episodes=4))
    solved = ev(keydoor_policy())
    assert (solved["eval/success_rate"], solved["eval/val_success_rate"]) == (1.0, 1.0)
    assert solved["eval/return_mean"] == 1.0
    stuck = ev(constant(31, 4, UP))
    assert (stuck["eval/success_rate"], stuck["eval/val_success_rate"], stuck["eval/return_mean"]) == (0.0, 0.0, 0.0)


def test_success_is_lasting_where_termination_is_failure():
    # CartPole: a constant push topples the pole (terminated) on every seed, which is a failure there
    ev = Evaluator(env_cfg=EnvConfig(id="CartPole-v1"), eval_cfg=EvalConfig(episodes=3, validation_episodes=2))
    out = ev(constant(4, 2, 0))
    assert out["eval/return_mean"] < 20 and out["eval/success_rate"] == 0.0 and out["eval/val_success_rate"] == 0.0


def test_selected_snapshot_reports_its_success_rate():
    rows = [
        {"updates": 100, "eval/return_mean": 0.2, "eval/return_std": 0.1, "eval/val_return_mean": 0.3,
         "eval/success_rate": 0.25},
        {"updates": 200, "eval/return_mean": 0.9, "eval/return_std": 0.1, "eval/val_return_mean": 0.8,
         "eval/success_rate": 0.95},
        {"updates": 300, "eval/return_mean": 0.95, "eval/return_std": 0.1, "eval/val_return_mean": 0.7,
         "eval/success_rate": 1.0},
    ]
    assert selection_figures(rows, 0.85)["selected_success_rate"] == 0.95  # picked on validation, not test
    rows[1]["eval/success_rate"] = ""  # a CSV row written before the column existed
    assert selection_figures(rows, 0.85)["selected_success_rate"] is None
    assert {"eval/success_rate", "eval/val_success_rate"} <= set(CSV_COLUMNS)
