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
