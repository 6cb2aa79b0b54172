"""A tiny sweep with every arm through Tune on a real 2-CPU Ray, then `rrt-ray report` on it."""

import importlib.util
import json
from pathlib import Path

import pandas as pd
import pytest

from rrt_ray.report import tables as report
from rrt_ray.tune.tuner import REPORT_KEYS, sweep

ROOT = Path(__file__).resolve().parents[2]
ALL_ARMS = ["rrt", "rrt_online", "fixed_buffer", "dqn", "rllib_dqn", "rllib_rrt"]
if importlib.util.find_spec("stable_baselines3") is not None:  # a core dependency; skipped only in a broken install
    ALL_ARMS.append("sb3_dqn")


@pytest.mark.ray
def test_tiny_sweep_all_arms_then_report(ray_local, tmp_path):
    sweep_file = tmp_path / "all_arms.yaml"
    sweep_file.write_text(
        f"base: {ROOT / 'configs/cartpole_quick.yaml'}\n"
        + f"arms: {json.dumps(ALL_ARMS)}\nseeds: [0]\ngrid: {{tree.rollout_k: [5]}}\n"
        + "set: {learner.updates: 30, learner.eval_every: 15, learner.batch_size: 32, guide.pool_size: 300,"
          " tree.n_samples: 120, eval.episodes: 3, network.hidden: [32], explorer.warmup_steps: 20,"
          # sb3_dqn: RL Zoo's CartPole settings would not learn before step 1,000
          " baselines.sb3_overrides: {learning_starts: 10, train_freq: 16, gradient_steps: 4}}\n")
    experiment, grid, errors = sweep(str(sweep_file), out_dir=str(tmp_path / "out"))
    assert errors == []
    assert len(grid) == len(ALL_ARMS)

    # every arm reports the same metric keys to Tune
    # (a trial that made no update has no TD loss: rllib_dqn's tuned example learns after 1,000 env steps)
    keys = {}
    for result in grid:
        df = result.metrics_dataframe
        found = {c for c in df.columns if c in REPORT_KEYS or c.startswith("eval/")}
        keys[result.config["trial"]["arm"]] = found | ({"learner/td_loss"} if df["updates"].max() == 0 else set())
    assert all(k == keys["rrt"] for k in keys.values()), {a: k ^ keys["rrt"] for a, k in keys.items() if k != keys["rrt"]}
    assert {"eval/return_mean", "eval/val_return_mean", "env_steps", "updates"} <= keys["rrt"]

    # Tune reused one process for every trial (reuse_actors), and a trial that ran after three others in it gives
    # the numbers of the same config run afresh in this process: run() carries nothing from one run to the next
    pids = {int(json.loads(line)["pid"]) for r in grid for line in (Path(r.path) / "result.json").read_text().splitlines()}
    assert len(pids) < len(grid), pids
    from rrt_ray.arms.run import run
    from rrt_ray.config import build_config
    from rrt_ray.tune.sweep import load_sweep, trial_overrides

    _, base, trials = load_sweep(sweep_file)
    dqn_trial = next(t for t in trials if t["arm"] == "dqn")
    run(build_config(base["base"], {**base["fixed"], **trial_overrides(dqn_trial)}), tmp_path / "fresh")
    swept = next(Path(r.path) for r in grid if r.config["trial"]["arm"] == "dqn")
    numbers = ["updates", "env_steps", "eval/return_mean", "eval/val_return_mean", "learner/td_loss", "learner/q_mean"]
    fresh = pd.read_csv(tmp_path / "fresh" / "evaluations.csv")[numbers]
    pd.testing.assert_frame_equal(pd.read_csv(swept / "run" / "evaluations.csv")[numbers], fresh)

    # each trial left an ordinary run folder; the report reads them all
    summaries = sorted(experiment.glob("*/run/summary.json"))
    assert len(summaries) == len(ALL_ARMS)
    for path in summaries:  # every arm's summary picks its snapshot on the validation seeds
        for arm in json.loads(path.read_text())["arms"].values():
            assert arm["selected_eval_mean"] is not None and arm["selected_updates"] is not None, path
    out = report.main(experiment)
    table = pd.read_csv(out / "report.csv")
    assert set(table["arm"]) == set(ALL_ARMS) - {"rrt_online"}  # rrt_online is rrt, mode online
    assert "run.mode" in table.columns and table["selected_mean"].notna().all()
    pngs = list(out.glob("*.png"))
    assert any(p.name.startswith("convergence_CartPole-v1") for p in pngs)
    assert any(p.name.startswith("coverage_CartPole-v1") for p in pngs)
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


@pytest.mark.ray
def test_a_diverged_trial_is_named_not_taken_for_a_result(ray_local, tmp_path):
    """learner.lr = 1e6 diverges (on_divergence: stop): Tune sees the trial end normally, `diverged` finds
    it by its run summary, so `rrt-ray sweep` can exit 1 naming it."""
    from rrt_ray.tune.tuner import diverged

    sweep_file = tmp_path / "lr.yaml"
    sweep_file.write_text(
        f"base: {ROOT / 'configs/cartpole_quick.yaml'}\n"
        + "arms: [fixed_buffer]\nseeds: [0]\ngrid: {learner.lr: [0.001, 1000000.0]}\n"
        + "set: {learner.updates: 30, learner.eval_every: 15, learner.batch_size: 32, guide.pool_size: 300,"
          " tree.n_samples: 120, eval.episodes: 3, network.hidden: [32]}\n")
    experiment, grid, errors = sweep(str(sweep_file), out_dir=str(tmp_path / "out"))
    assert errors == [] and len(grid) == 2
    stopped = diverged(grid)
    assert len(stopped) == 1, stopped
    status = {str(r.path): json.loads((Path(r.path) / "run" / "summary.json").read_text()) for r in grid}
    assert status[stopped[0]]["status"] == "diverged" and status[stopped[0]]["diverged"][0]["arm"].startswith("fixed_buffer")
    assert [s["status"] for p, s in status.items() if p != stopped[0]] == ["complete"]
