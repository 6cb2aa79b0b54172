"""Every arm of ours leaves its selected snapshot as a policy file: scored again, it gives the summary's
figure bit for bit; a resume ends with the same files; a rollout renders. Inline, no Ray."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rrt_ray.arms.run import run
from rrt_ray.config import EnvConfig, build_config
from rrt_ray.envs import make_env
from rrt_ray.evaluation import policy as pol
from rrt_ray.evaluation.evaluate import greedy_returns

# dqn learns a little here, so the selected snapshot (update 500, test 54.0) is not the final one (41.8)
TINY_DQN = {"run.arms": ["dqn", "fixed_buffer"], "run.progress": False, "network.hidden": [32],
            "learner.updates": 600, "learner.eval_every": 50, "learner.lr": 3.0e-3, "learner.batch_size": 32,
            "learner.gamma": 0.99, "baselines.dqn_env_steps": 1500, "baselines.fixed_buffer_size": 300,
            "eval.episodes": 5, "eval.validation_episodes": 5}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[Path, dict]:
    return run(build_config({}, TINY_DQN), tmp_path_factory.mktemp("policy") / "run")


def test_each_arm_writes_its_selected_snapshot_and_the_summary_names_it(tiny_run):
    run_dir, summary = tiny_run
    for arm, entry in summary["arms"].items():
        assert entry["policy_path"] == f"policies/{arm}.npz" and entry["policy_selection"] == "validation"
        p = pol.read_policy(run_dir / entry["policy_path"])
        assert p.header["selected"]["updates"] == entry["selected_updates"]
        assert p.header["selected"]["test_mean"] == entry["selected_eval_mean"]
        assert p.header["selected"]["val_mean"] == entry["selected_val_mean"]
    dqn = summary["arms"]["dqn"]
    assert dqn["selected_updates"] != dqn["updates"] and dqn["selected_eval_mean"] != dqn["eval_return_mean"]


def test_scored_again_it_reproduces_the_summary_exactly(tiny_run):
    run_dir, summary = tiny_run
    cfg = pol.run_config(run_dir)
    for arm, entry in summary["arms"].items():
        scores = pol.score_policy(cfg, pol.load_policy(run_dir, arm))
        assert scores["eval/return_mean"] == entry["selected_eval_mean"]
        assert scores["eval/val_return_mean"] == entry["selected_val_mean"]
    other = pol.score_policy(cfg, pol.load_policy(run_dir, "dqn"), episodes=7, seed_base=123)
    assert other["eval/episodes"] == 7.0 and other["seeds"] == [123, 129]


def test_load_policy_without_an_arm_picks_on_validation(tiny_run):
    run_dir, summary = tiny_run
    best = max(summary["arms"], key=lambda a: summary["arms"][a]["selected_val_mean"])
    assert pol.load_policy(run_dir).arm == best
    with pytest.raises(pol.PolicyError, match="--arm='rrt': is not an arm of this run"):
        pol.load_policy(run_dir, "rrt")


def test_render_png_is_the_evaluators_first_test_episode(tiny_run, tmp_path):
    from rrt_ray.evaluation.render import render

    run_dir, _ = tiny_run
    cfg = pol.run_config(run_dir)
    p = pol.load_policy(run_dir, "dqn")
    out = render(p, tmp_path / "dqn.png", cfg.eval.seed_base)
    assert (tmp_path / "dqn.png").stat().st_size > 1000
    assert (tmp_path / "dqn.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    returns, _ = greedy_returns(make_env(EnvConfig(id="CartPole-v1")), p.q, [cfg.eval.seed_base])
    assert out["return"] == returns[0]  # Gymnasium's own env, the same episode the evaluator scored


def test_without_validation_the_final_snapshot_is_saved_and_said(tmp_path):
    _, summary = run(build_config({}, {**TINY_DQN, "run.arms": ["fixed_buffer"], "eval.validation_episodes": 0,
                                       "learner.updates": 100}), tmp_path / "run")
    entry = summary["arms"]["fixed_buffer"]
    assert entry["policy_selection"].startswith("final") and entry["selected_eval_mean"] is None
    p = pol.load_policy(tmp_path / "run")
    assert p.header["selected"]["updates"] == 100
    assert pol.score_policy(pol.run_config(tmp_path / "run"), p)["eval/return_mean"] == entry["eval_return_mean"]


def read_policies(run_dir: Path) -> dict:
    out = {}
    for path in sorted((run_dir / "policies").glob("*.npz")):
        with np.load(path, allow_pickle=False) as z:
            out[path.stem] = {k: z[k] for k in z.files}
    return out


def assert_same_policies(a: Path, b: Path) -> None:
    pa, pb = read_policies(a), read_policies(b)
    assert sorted(pa) == sorted(pb) and pa
    for arm in pa:
        assert sorted(pa[arm]) == sorted(pb[arm])
        for key in pa[arm]:
            np.testing.assert_array_equal(pa[arm][key], pb[arm][key], err_msg=f"{arm}.{key}")


class Cut(Exception):
    pass


def test_a_resume_from_the_checkpoint_alone_ends_with_the_same_policy_files(tiny_run, tmp_path):
    """As a Tune retry does: only checkpoint/ survives; the finished arm's policy comes back from it."""
    reference, _ = tiny_run
    cfg = build_config({}, TINY_DQN)

    def cut(row):
        if row["arm"] == "fixed_buffer":
            raise Cut

    with pytest.raises(Cut):
        run(cfg, tmp_path / "cut", on_row=cut)
    assert (tmp_path / "cut" / "checkpoint" / "policies" / "dqn.npz").is_file()
    shutil.copytree(tmp_path / "cut" / "checkpoint", tmp_path / "saved" / "checkpoint")
    run(cfg, tmp_path / "elsewhere", resume=tmp_path / "saved" / "checkpoint")
    assert_same_policies(reference, tmp_path / "elsewhere")
    summary = json.loads((tmp_path / "elsewhere" / "summary.json").read_text())
    assert summary["arms"]["dqn"]["policy_path"] == "policies/dqn.npz"


def test_a_torn_policy_in_the_checkpoint_is_refused_before_anything_changes(tmp_path):
    cfg = build_config({}, {**TINY_DQN, "run.arms": ["fixed_buffer", "dqn"], "learner.updates": 100})

    def cut(row):
        if row["arm"] == "dqn":
            raise Cut

    with pytest.raises(Cut):
        run(cfg, tmp_path / "cut", on_row=cut)
    kept = tmp_path / "cut" / "checkpoint" / "policies" / "fixed_buffer.npz"
    kept.write_bytes(kept.read_bytes()[:100])
    before = {p: p.read_bytes() for p in (tmp_path / "cut").rglob("*") if p.is_file()}
    with pytest.raises(Exception, match=r"fixed_buffer.npz': not a readable policy file .*left as it was"):
        run(cfg, None, resume=tmp_path / "cut")
    assert {p: p.read_bytes() for p in (tmp_path / "cut").rglob("*") if p.is_file()} == before


def test_an_online_loop_resumed_after_its_selected_snapshot_keeps_it(tmp_path):
    """Selected at update 250 (validation 51.3), final at 300 (16.8): cut at the last evaluation, the loop
    resumes from its checkpoint at 250, and only that checkpoint knows the selected weights."""
    from tests.integration.test_distributed_inline import TINY_ONLINE

    cfg = build_config({}, {**TINY_ONLINE, "learner.lr": 3.0e-3, "learner.eval_every": 50, "run.seed": 1})
    _, full = run(cfg, tmp_path / "full")
    assert full["arms"]["rrt"]["selected_updates"] == 250 and full["arms"]["rrt"]["updates"] == 300

    def cut(row):
        if row["updates"] == 300:
            raise Cut

    with pytest.raises(Cut):
        run(cfg, tmp_path / "cut", on_row=cut)
    _, resumed = run(cfg, None, resume=tmp_path / "cut")
    assert resumed["arms"]["rrt"]["selected_updates"] == 250
    assert_same_policies(tmp_path / "full", tmp_path / "cut")


def test_eval_says_differs_and_exits_1_when_the_summary_disagrees(tiny_run, tmp_path, capsys):
    run_dir, _ = tiny_run
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    summary = json.loads((copy / "summary.json").read_text())
    summary["arms"]["dqn"]["selected_eval_mean"] += 0.5
    (copy / "summary.json").write_text(json.dumps(summary))
    assert pol.eval_run(copy, arm="dqn") == 1
    assert "summary selected_eval_mean DIFFERS" in capsys.readouterr().out
    assert pol.eval_run(run_dir, arm="dqn") == 0
    assert "summary selected_eval_mean reproduced exactly" in capsys.readouterr().out
