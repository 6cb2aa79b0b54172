"""The sb3_dqn arm end to end through `rrt_ray.arms.run.run`: Stable-Baselines3's own learn() on the standard
Gymnasium env, at exactly the arm's env-step budget, every snapshot scored by our evaluator."""

import json

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("stable_baselines3")

from rrt_ray.arms.run import run  # noqa: E402
from rrt_ray.config import build_config  # noqa: E402

# CartPole, RL Zoo's settings (train_freq 256, gradient_steps 128) but learning from step 100
TINY = {"run": {"arms": ["sb3_dqn"], "progress": False}, "env": {"id": "CartPole-v1"},
        "learner": {"updates": 100, "eval_every": 50},  # 2 evaluations after step 0, as the dqn arm would make
        "baselines": {"sb3_overrides": {"learning_starts": 100}}, "eval": {"episodes": 10, "validation_episodes": 5}}


def _run(tmp_path, name, **steps):
    cfg = build_config({**TINY, "tree": {"n_samples": steps["n"]}})
    run_dir, summary = run(cfg, tmp_path / name)
    return run_dir, summary, pd.read_csv(run_dir / "evaluations.csv")


def test_sb3_dqn_stops_at_exactly_the_budget_inside_a_train_freq_block(tmp_path):
    # 500 env steps: blocks end at 256 (128 updates) and would end at 512; the callback stops SB3 at 500
    run_dir, summary, rows = _run(tmp_path, "mid_block", n=500)
    arm = summary["arms"]["sb3_dqn"]
    assert arm["env_steps_by_phase"] == {"sb3_sampled": 500} and arm["env_steps"] == 500
    assert arm["updates"] == 128
    assert rows["env_steps"].tolist() == [0, 250, 500] and rows["updates"].tolist() == [0, 0, 128]
    assert rows["eval/val_return_mean"].notna().all() and (rows["eval/val_episodes"] == 5).all()
    assert (rows["eval/episodes"] == 10).all()
    assert arm["selected_eval_mean"] is not None and arm["selected_val_mean"] is not None
    sb3 = arm["sb3"]
    assert sb3["hyperparameters"]["learning_starts"] == 100 and sb3["hyperparameters"]["net_arch"] == [256, 256]
    assert sb3["hyperparameters"]["learning_rate"] == 2.3e-3 and "CartPole-v1" in sb3["source"]
    assert sb3["evaluations"] == 2 and arm["wall_s"] > 0
    assert json.loads((run_dir / "summary.json").read_text())["arms"]["sb3_dqn"]["updates"] == 128
    with np.load(run_dir / "buffers" / "sb3_dqn.npz") as buf:  # SB3 stores each step but the stopping one
        assert len(buf["obs"]) == 499


def test_sb3_dqn_on_a_block_boundary_learn_stops_itself_after_the_blocks_updates(tmp_path):
    _, summary, rows = _run(tmp_path, "boundary", n=512)
    arm = summary["arms"]["sb3_dqn"]
    assert arm["env_steps"] == 512 and arm["updates"] == 256
    assert rows["env_steps"].tolist() == [0, 256, 512] and rows["updates"].tolist()[-1] == 256


def test_sb3_dqn_gives_back_the_global_generators(tmp_path):
    """SB3 seeds Python's, NumPy's and torch's global generators; the arm puts them back for the arms after it."""
    import random

    import torch

    before = random.getstate(), np.random.get_state()[1].copy(), torch.random.get_rng_state().clone()
    _run(tmp_path, "rng", n=300)
    assert random.getstate() == before[0]
    assert (np.random.get_state()[1] == before[1]).all()
    assert torch.equal(torch.random.get_rng_state(), before[2])
