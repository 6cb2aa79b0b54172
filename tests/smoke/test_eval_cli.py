"""`rrt-ray eval` and `rrt_ray.load_policy` through fresh processes, on a run made with a tiny budget."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--set", "run.arms=[dqn,fixed_buffer]", "--set", "learner.updates=100", "--set", "learner.eval_every=50",
        "--set", "learner.lr=3e-3", "--set", "learner.batch_size=32", "--set", "baselines.dqn_env_steps=400",
        "--set", "baselines.fixed_buffer_size=300", "--set", "eval.episodes=5", "--set", "eval.validation_episodes=5",
        "--set", "network.hidden=[32]"]


def cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "rrt_ray", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("eval") / "run"
    proc = cli("run", str(ROOT / "configs/cartpole_quick.yaml"), *TINY, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_eval_with_defaults_reproduces_selected_eval_mean_exactly(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    proc = cli("eval", str(run_dir), "--json")
    assert proc.returncode == 0, proc.stderr
    got = {r["arm"]: r for r in json.loads(proc.stdout)}
    assert set(got) == {"dqn", "fixed_buffer"}
    for arm, r in got.items():
        assert r["eval/return_mean"] == summary["arms"][arm]["selected_eval_mean"] and r["reproduced"] is True
    text = cli("eval", str(run_dir), "--arm", "dqn")
    assert text.returncode == 0 and text.stdout.count("\n") == 1
    assert "summary selected_eval_mean reproduced exactly" in text.stdout


def test_eval_other_seeds_and_a_png_strip(run_dir, tmp_path):
    png = tmp_path / "dqn.png"
    proc = cli("eval", str(run_dir), "--arm", "dqn", "--episodes", "3", "--seed-base", "77", "--render", str(png))
    assert proc.returncode == 0, proc.stderr
    assert "over 3 episodes (seeds 77..79)" in proc.stdout and "not compared" in proc.stdout
    assert f"rendered seed 77" in proc.stdout and png.stat().st_size > 1000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert proc.stderr == ""  # no sound-card or display noise from pygame


def test_load_policy_in_a_fresh_process(run_dir):
    code = ("import sys, numpy as np, rrt_ray\n"
            "assert 'torch' not in sys.modules and 'gymnasium' not in sys.modules, 'import rrt_ray is light'\n"
            f"p = rrt_ray.load_policy({str(run_dir)!r}, arm='dqn')\n"
            "a = p(np.zeros(4, np.float32)); b = p(np.zeros((3, 4), np.float32))\n"
            "assert isinstance(a, int) and b.shape == (3,) and b.dtype == np.int64\n"
            "print(p.arm, p.header['kind'], p.header['selected']['updates'])\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((run_dir / "summary.json").read_text())
    assert proc.stdout.split() == ["dqn", "mlp_q", str(summary["arms"]["dqn"]["selected_updates"])]


@pytest.mark.parametrize("args, message", [
    (["{missing}"], "RUN_DIR='{missing}': no such folder"),
    (["{empty}"], "RUN_DIR='{empty}': no summary.json"),
    (["{run}", "--arm", "rrt"], "--arm='rrt': is not an arm of this run (arms with a policy: dqn, fixed_buffer)"),
    (["{run}", "--episodes", "0"], "--episodes=0: must be >= 1"),
    (["{run}", "--seed-base", "-1"], "--seed-base=-1: must be >= 0"),
    (["{run}", "--render", "{tmp}/x.gif"], "--render='{tmp}/x.gif': give a .png"),
    (["{run}", "--render", "{tmp}/no/x.png"], "does not exist"),
])
def test_bad_input_is_one_line_and_exit_2(run_dir, tmp_path, args, message, cli_main):
    (tmp_path / "empty").mkdir()
    names = {"missing": tmp_path / "missing", "empty": tmp_path / "empty", "run": run_dir, "tmp": tmp_path}
    code, out, err = cli_main("eval", *[a.format(**names) for a in args], cwd=ROOT)  # in process: the checks' logic
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("rrt-ray: error: ")
    assert message.format(**names) in err and out == ""


def test_a_run_whose_summary_names_no_policy(run_dir, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    for entry in summary["arms"].values():
        del entry["policy_path"]  # as a run from before policies were saved
    (old / "summary.json").write_text(json.dumps(summary))
    proc = cli("eval", str(old), timeout=120)
    assert proc.returncode == 2 and "no arm saved a policy" in proc.stderr and proc.stderr.count("\n") == 1


def test_mp4_without_moviepy_says_to_use_png(run_dir, tmp_path):
    import importlib.util

    if importlib.util.find_spec("moviepy") is not None:
        proc = cli("eval", str(run_dir), "--arm", "dqn", "--render", str(tmp_path / "x.mp4"))
        assert proc.returncode == 0, proc.stderr
        assert (tmp_path / "x.mp4").stat().st_size > 1000
    else:
        proc = cli("eval", str(run_dir), "--render", str(tmp_path / "x.mp4"), timeout=120)
        assert proc.returncode == 2 and "use a .png strip" in proc.stderr and proc.stderr.count("\n") == 1
        assert not (tmp_path / "x.mp4").exists()
