"""`rrt-ray report`: tables over seeds, coverage on a fixed grid, PNGs, and the empty-folder error.

The fixture is a Tune-like experiment folder of four synthetic run folders (rrt + fixed_buffer,
seeds 0 and 1, tree.rollout_k 1 and 5) on MountainCar-v0, plus Tune's own files and one
unfinished run. Every expected figure below is worked out by hand from the literals.
"""

import csv
import json
import math

import numpy as np
import pandas as pd
import pytest
import yaml

from rrt_ray.config import Config, ConfigError, EnvConfig, RunConfig, TreeConfig
from rrt_ray.evaluation.results import CSV_COLUMNS
from rrt_ray.report import tables as report

ENV = "MountainCar-v0"  # solved at >= -110; termination = the goal
UPDATES = [0, 100, 200]
# (arm, rollout_k, seed) -> eval/return_mean at UPDATES (rrt: the fresh agent)
CURVES = {
    ("rrt", 5, 0): [-200, -150, -100],  # solves at 200
    ("rrt", 5, 1): [-200, -105, -130],  # solves at 100, ends at -130
    ("rrt", 1, 0): [-200, -170, -150],  # never solves
    ("rrt", 1, 1): [-200, -108, -160],  # solves at 100
    ("fixed_buffer", 5, 0): [-200, -195, -190],
    ("fixed_buffer", 5, 1): [-200, -200, -200],
    ("fixed_buffer", 1, 0): [-200, -195, -190],
    ("fixed_buffer", 1, 1): [-200, -200, -200],
}
# the same evaluations' validation means: they pick the selected snapshot and updates-to-solve
VAL = {
    ("rrt", 5, 0): [-200, -140, -105],  # selects 200 (test -100); solves at 200
    ("rrt", 5, 1): [-200, -120, -108],  # selects 200 (test -130, not the best test -105); solves at 200, not 100
    ("rrt", 1, 0): [-200, -160, -160],  # tie: selects the earliest, 100 (test -170); never solves
    ("rrt", 1, 1): [-200, -109, -150],  # selects 100 (test -108); solves at 100
    ("fixed_buffer", 5, 0): [-200, -195, -190],
    ("fixed_buffer", 5, 1): [-200, -200, -200],  # all tied: selects 0
    ("fixed_buffer", 1, 0): [-200, -195, -190],
    ("fixed_buffer", 1, 1): [-200, -200, -200],
}
GUIDE = [-200, -180, -170]
PHASES = {"rrt": {"guide_pool": 500, "tree": 300}, "fixed_buffer": {"random_pool": 300}}
N = 300  # transitions per buffer


def cell_centre(i, j, plane=report.STATE_PLANES[ENV], bins=40):
    (x0, x1), (y0, y1) = plane.x_range, plane.y_range
    return x0 + (i + 0.5) * (x1 - x0) / bins, y0 + (j + 0.5) * (y1 - y0) / bins


def buffer(arm, k):
    """rrt: N points over k+5 cells (10 for K=5, 6 for K=1), 30 at the goal; fixed_buffer: one cell, no goal."""
    cells = [(i, 20) for i in range(k + 5)] if arm == "rrt" else [(15, 20)]
    obs = np.array([cell_centre(*cells[n % len(cells)]) for n in range(N)], np.float32)
    terminated = np.zeros(N, bool)
    if arm == "rrt":
        terminated[:30] = True
    return dict(obs=obs, action=np.zeros(N, np.int64), reward=-np.ones(N, np.float32), next_obs=obs,
                terminated=terminated, truncated=np.zeros(N, bool), weights_version=np.zeros(N, np.int32))


def write_run(path, k, seed, arms=("rrt", "fixed_buffer")):
    path.mkdir(parents=True)
    cfg = Config(run=RunConfig(name="synthetic", seed=seed, arms=list(arms), out_dir=str(path.parent)),
                 env=EnvConfig(id=ENV), tree=TreeConfig(rollout_k=k, n_samples=N))
    (path / "config.yaml").write_text(cfg.to_yaml())
    (path / "buffers").mkdir()
    rows, arms_summary = [], {}
    for arm in arms:
        steps = sum(PHASES[arm].values())
        curve = CURVES[(arm, k, seed)]
        val = VAL[(arm, k, seed)]
        phases = [("guide", GUIDE, [0] * 3, 500), ("fresh", curve, val, steps)] if arm == "rrt" else [
            ("train", curve, val, steps)]
        for phase, returns, val_returns, env_steps in phases:
            rows += [{"arm": arm, "phase": phase, "updates": u, "env_steps": env_steps, "wall_s": 0.1 * u,
                      "eval/return_mean": r, "eval/return_std": 5.0, "eval/return_min": r - 10,
                      "eval/return_max": r + 10, "eval/episodes": 10, "eval/paper_style_return": r + 20,
                      "eval/val_return_mean": v, "eval/val_return_std": 4.0, "eval/val_episodes": 5}
                     for u, r, v in zip(UPDATES, returns, val_returns)]
        sel = int(np.argmax(val))  # the first of equal maxima
        solved = [i for i, v in enumerate(val) if v >= -110]
        arms_summary[arm] = {
            "eval_return_mean": curve[-1], "eval_return_std": 5.0, "selected_eval_mean": curve[sel],
            "selected_eval_std": 5.0, "selected_val_mean": val[sel], "selected_updates": UPDATES[sel],
            "updates_to_solve": UPDATES[solved[0]] if solved else None,
            "solve_test_mean": curve[solved[0]] if solved else None,
            "paper_style_best": max(curve) + 20, "env_steps": steps, "env_steps_by_phase": PHASES[arm],
            "updates": UPDATES[-1], "wall_s": 1.0}
        np.savez_compressed(path / "buffers" / f"{arm}.npz", **buffer(arm, k))
    arms_summary["rrt"]["tree"] = {"tree/winning_sample_ratio": 0.1, "tree/nodes": float(N)}
    with open(path / "evaluations.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (path / "summary.json").write_text(json.dumps(
        {"name": "synthetic", "env": ENV, "seed": seed, "mode": "paper", "solved_threshold": -110.0,
         "eval_episodes": 10, "paper_style_seed": 42, "arms": arms_summary, "notes": []}))


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """A Tune-like experiment folder: one run folder per trial beside Tune's files, and one unfinished trial."""
    exp = tmp_path_factory.mktemp("exp")
    (exp / "experiment_state-2025-01-01.json").write_text("{}")
    for k in (1, 5):
        for seed in (0, 1):
            trial = exp / f"trainable_{k}_{seed}_abc"
            write_run(trial / "run", k, seed)
            (trial / "params.json").write_text(json.dumps({"tree.rollout_k": k, "run.seed": seed}))
            (trial / "result.json").write_text(json.dumps({"eval/return_mean": -1.0}) + "\n")
            (trial / "progress.csv").write_text("eval/return_mean\n-1.0\n")
    crashed = exp / "trainable_9_0_xyz" / "run"
    crashed.mkdir(parents=True)
    (crashed / "config.yaml").write_text(Config().to_yaml())
    (crashed / "evaluations.csv").write_text(",".join(CSV_COLUMNS) + "\n")
    out = report.main(exp)
    return exp, out


def table_row(out, arm, k):
    t = pd.read_csv(out / "report.csv")
    row = t[(t["arm"] == arm) & (t["tree.rollout_k"] == k)]
    assert len(row) == 1
    return row.iloc[0]


def test_writes_default_folder_with_one_row_per_arm_and_k(experiment):
    exp, out = experiment
    assert out == exp / "report"
    t = pd.read_csv(out / "report.csv")
    assert list(t["arm"]) == ["rrt", "rrt", "fixed_buffer", "fixed_buffer"]
    assert list(t["tree.rollout_k"]) == [1, 5, 1, 5]
    assert set(t["env"]) == {ENV} and set(t["n_seeds"]) == {2}
    # only the swept field becomes a column: not the seed, name or out_dir
    assert not {"run.seed", "run.name", "run.out_dir"} & set(t.columns)


def test_figures_over_seeds_by_hand(experiment):
    _, out = experiment
    r = table_row(out, "rrt", 5)
    assert r.final_mean == pytest.approx(-115.0)  # (-100 + -130) / 2
    assert r.final_std == pytest.approx(math.sqrt(2 * 15 ** 2))  # sample std of -100, -130 = 21.21
    # validation picks updates 200 in both seeds: test -100 and -130 (seed 1's best test, -105, is not reported)
    assert (r.selected_mean, r.selected_std) == (pytest.approx(-115.0), pytest.approx(math.sqrt(2 * 15 ** 2)))
    assert r.paper_style_best_mean == pytest.approx(-82.5)
    assert r.env_steps == 800 and r.n_solved == 2 and r.updates_to_solve_median == 200  # validation: 200, 200
    assert r.solve_test_mean == pytest.approx(-115.0)  # the test means at those rows
    assert r.winning_ratio == pytest.approx(0.1)  # 30 of 300 terminated
    assert r.coverage == pytest.approx(10 / 1600)
    r = table_row(out, "rrt", 1)
    assert (r.final_mean, r.final_std) == (pytest.approx(-155.0), pytest.approx(math.sqrt(50)))
    # seed 0 ties at 100 and 200 (validation -160): the earliest, test -170; seed 1 selects 100, test -108
    assert (r.selected_mean, r.selected_std) == (pytest.approx(-139.0), pytest.approx(62 / math.sqrt(2)))
    assert r.n_solved == 1 and r.updates_to_solve_median == 100  # only seed 1 solved
    assert r.coverage == pytest.approx(6 / 1600)
    r = table_row(out, "fixed_buffer", 5)
    assert (r.final_mean, r.final_std) == (pytest.approx(-195.0), pytest.approx(math.sqrt(50)))
    assert r.n_solved == 0 and math.isnan(r.updates_to_solve_median)
    assert (r.selected_mean, r.selected_std) == (pytest.approx(-195.0), pytest.approx(math.sqrt(50)))  # 200; 0 (tie)
    assert r.coverage == pytest.approx(1 / 1600) and r.winning_ratio == 0.0


def test_markdown_table_rows(experiment):
    _, out = experiment
    md = (out / "report.md").read_text()
    assert "## MountainCar-v0 (solved at ≥ -110)" in md
    assert "Varies across these runs: `tree.rollout_k` (1, 5)." in md
    assert ("| arm | `tree.rollout_k` | seeds (n) | selected eval return | selected: median over seeds | final eval return | env steps (all phases) "
            "| updates-to-solve (validation) |") in md
    assert ("| rrt | 1 | 2 (0, 1) | -139.0 ± 43.8 | -139.0 (1/2 ≥ solved) | -155.0 ± 7.1 | 800 (guide_pool 500 + tree 300) | 100 (1/2 solved) "
            "| -109.0 | 10.0% | 0.375% |") in md
    assert ("| rrt | 5 | 2 (0, 1) | -115.0 ± 21.2 | -115.0 (1/2 ≥ solved) | -115.0 ± 21.2 | 800 (guide_pool 500 + tree 300) | 200 (2/2 solved) "
            "| -82.5 | 10.0% | 0.625% |") in md
    assert "| fixed_buffer | 1 | 2 (0, 1) | -195.0 ± 7.1 | -195.0 (0/2 ≥ solved) | -195.0 ± 7.1 | 300 (random_pool 300) | — (0/2 solved) " in md
    assert "trainable_9_0_xyz" in md  # the unfinished trial is named in the notes, not counted


def test_pngs_are_valid_images(experiment):
    import matplotlib.image

    _, out = experiment
    names = sorted(p.name for p in out.glob("*.png"))
    assert names == [f"{kind}_{ENV}_tree.rollout_k={k}.png" for kind in ("convergence", "coverage") for k in (1, 5)]
    md = (out / "report.md").read_text()
    for name in names:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
        h, w, _ = matplotlib.image.imread(out / name).shape
        assert h > 300 and w > 600
        assert f"]({name})" in md


def test_single_run_folder_and_out(tmp_path):
    run = tmp_path / "one"
    write_run(run, 5, 0, arms=("rrt",))
    out = report.main(run, out=tmp_path / "elsewhere")
    assert out == tmp_path / "elsewhere" and (out / "report.md").is_file()
    t = pd.read_csv(out / "report.csv")
    assert list(t["arm"]) == ["rrt"] and "tree.rollout_k" not in t.columns  # nothing varies
    assert t["final_mean"][0] == -100 and math.isnan(t["final_std"][0])  # one seed: no std


def test_coverage_on_a_fixed_grid():
    plane = report.STATE_PLANES[ENV]
    counts, outside = report.grid_counts(np.full(500, -0.5), np.zeros(500), plane.x_range, plane.y_range)
    assert report.coverage(counts) == 1 / 1600 and outside == 0 and counts.sum() == 500
    # the upper bounds belong to the last cells; points off the grid are counted apart
    counts, outside = report.grid_counts(np.array([0.6, -1.2, 0.7]), np.array([0.07, -0.07, 0.0]),
                                         plane.x_range, plane.y_range)
    assert counts[39, 39] == 1 and counts[0, 0] == 1 and outside == 1
    assert report.coverage(np.ones((40, 40))) == 1.0


def test_acrobot_angles_and_cartpole_winning():
    theta = np.array([[0.5, -2.0], [3.0, 1.0]])
    obs = np.column_stack([np.cos(theta[:, 0]), np.sin(theta[:, 0]), np.cos(theta[:, 1]), np.sin(theta[:, 1]),
                           np.zeros(2), np.zeros(2)])
    t1, t2 = report.STATE_PLANES["Acrobot-v1"].project(obs)
    np.testing.assert_allclose(np.column_stack([t1, t2]), theta)
    assert report.winning_ratio(np.array([True, False]), goal_on_termination=False) is None
    assert report.winning_ratio(np.array([True, False, False, False]), goal_on_termination=True) == 0.25


def test_no_runs_is_a_one_line_config_error(tmp_path):
    (tmp_path / "tune_only").mkdir()
    (tmp_path / "tune_only" / "params.json").write_text("{}")
    for path in (tmp_path / "tune_only", tmp_path / "missing"):
        with pytest.raises(ConfigError, match=r"report: .* ") as err:
            report.main(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="no run folders under .*summary.json with config.yaml"):
        report.main(tmp_path / "tune_only")


def test_older_summary_is_reselected_on_validation_or_left_blank(tmp_path):
    """A summary.json without the validation-picked figures: they come from the rows' validation means;
    rows without any leave them blank. A test-picked updates_to_solve in it is not reported."""
    run = tmp_path / "old"
    write_run(run, 5, 1, arms=("rrt",))
    summary = json.loads((run / "summary.json").read_text())
    for key in ("selected_eval_mean", "selected_eval_std", "selected_val_mean", "selected_updates", "solve_test_mean"):
        del summary["arms"]["rrt"][key]
    summary["arms"]["rrt"].update(best_eval_mean=-105, updates_to_solve=100)  # picked on the test seeds
    (run / "summary.json").write_text(json.dumps(summary))
    t = pd.read_csv(report.main(run, out=tmp_path / "a") / "report.csv")
    assert t["selected_mean"][0] == -130 and t["updates_to_solve_median"][0] == 200  # validation: 200

    rows = pd.read_csv(run / "evaluations.csv").drop(columns=["eval/val_return_mean", "eval/val_return_std"])
    rows.to_csv(run / "evaluations.csv", index=False)
    out = report.main(run, out=tmp_path / "b")
    t = pd.read_csv(out / "report.csv")
    assert math.isnan(t["selected_mean"][0]) and t["n_solved"][0] == 0 and t["n_validated"][0] == 0
    assert "| rrt | 1 (1) | — (0/1 seeds with validation) | — | -130.0 | " in (out / "report.md").read_text()


def test_an_older_config_without_a_newer_field_groups_with_its_default(tmp_path):
    """A run written before a config field existed reads it as today's default, not as a group of its own."""
    write_run(tmp_path / "old", 5, 0, arms=("rrt",))
    write_run(tmp_path / "new", 5, 1, arms=("rrt",))
    old = yaml.safe_load((tmp_path / "old" / "config.yaml").read_text())
    del old["learner"]["divergence_limit"], old["network"]["input_norm"]
    (tmp_path / "old" / "config.yaml").write_text(yaml.safe_dump(old))
    t = pd.read_csv(report.main(tmp_path) / "report.csv")
    assert list(t["arm"]) == ["rrt"] and t["n_seeds"][0] == 2  # one group over both seeds
