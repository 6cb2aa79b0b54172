"""End to end: the README's quick CartPole protocol learns (fixed seed, the one evaluator)."""

import json

from rrt_ray.arms.run import run
from rrt_ray.config import load_config

RANDOM_POLICY_RETURN = 22.0  # CartPole-v1 mean return of a uniformly random policy
# The protocol's training budget as shipped; fewer evaluation episodes: with the config's 100 test + 50
# validation episodes at each of the 44 evaluations, scoring took half the test's time, and 30 test seeds
# still put a broken learner (~random, 22) far below the thresholds
FEWER_EVAL_EPISODES = {"eval.episodes": 30, "eval.validation_episodes": 10}


def test_quick_cartpole_protocol_learns(tmp_path):
    cfg = load_config("configs/cartpole_quick.yaml", FEWER_EVAL_EPISODES)
    run_dir, summary = run(cfg, tmp_path / "quick")
    arms = summary["arms"]
    # the rrt arm's fresh agent, trained on the 1k-transition forest only, is far above random
    # (seed 0 measured 167.1 ± 44.9 on the 30 test seeds, 164.9 on the config's 100; random is ~22)
    assert arms["rrt"]["eval_return_mean"] >= 4 * RANDOM_POLICY_RETURN, arms["rrt"]
    assert arms["rrt"]["env_steps"] == cfg.guide.pool_size + cfg.tree.n_samples
    assert arms["dqn"]["eval_return_mean"] >= 3 * RANDOM_POLICY_RETURN, arms["dqn"]
    assert json.loads((run_dir / "summary.json").read_text())["arms"].keys() == arms.keys()


ROBUST = {"env.id": "CartPole-v1", "run.env_steps": 600, "robustify.share": 0.25, "run.arms": ["rrt"],
          "learner.updates": 40, "learner.eval_every": 10, "learner.batch_size": 64, "network.hidden": [32],
          "eval.episodes": 3, "eval.validation_episodes": 2, "run.progress": False}


def _robust_rows(run_dir):
    import csv

    with open(run_dir / "evaluations.csv") as f:
        return [r for r in csv.DictReader(f) if r["phase"] == "robust"]


def _episodes_follow_the_forest(run_dir, tree_steps: int, total: int) -> None:
    import numpy as np

    buffer = np.load(run_dir / "buffers" / "rrt.npz")
    assert len(buffer["obs"]) == total
    # the phase's episodes start from an env reset (CartPole: every state coordinate within 0.05 of zero)
    assert np.all(np.abs(buffer["obs"][tree_steps]) <= 0.05)


def test_robustify_retrain_counts_its_steps_and_trains_a_fresh_learner_on_forest_and_episodes(tmp_path):
    """robustify.share (learn: retrain): the tree gets the rest of the budget; the best snapshot's episodes join
    the forest's pool (the saved buffer holds both) and a fresh learner trains on it for learner.updates; every
    env step of both phases is counted in the arm's total."""
    cfg = load_config("configs/best/default.yaml", ROBUST)
    run_dir, summary = run(cfg, tmp_path / "robust")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps_by_phase"] == {"tree": 450, "robustify": 150}
    assert arm["env_steps"] == 600 and arm["updates"] == 80
    rows = _robust_rows(run_dir)
    assert [int(float(r["updates"])) for r in rows] == [0, 10, 20, 30, 40]  # a learner of its own, from update 0
    assert {int(float(r["env_steps"])) for r in rows} == {600}
    _episodes_follow_the_forest(run_dir, 450, 600)


def test_robustify_finetune_continues_the_snapshot_at_the_offline_rate(tmp_path):
    """learn: finetune: the snapshot keeps learning as the episodes come, at the offline phase's updates per step."""
    cfg = load_config("configs/best/default.yaml", {**ROBUST, "robustify.learn": "finetune"})
    run_dir, summary = run(cfg, tmp_path / "robust")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps_by_phase"] == {"tree": 450, "robustify": 150}
    assert arm["updates"] == 40 + round(40 * 150 / 450)
    rows = _robust_rows(run_dir)
    assert [int(float(r["updates"])) for r in rows] == [50, 53]  # every eval_every of the phase's, and its last
    assert int(float(rows[-1]["env_steps"])) == 600
    _episodes_follow_the_forest(run_dir, 450, 600)
