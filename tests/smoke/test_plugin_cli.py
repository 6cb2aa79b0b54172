"""The plug-in example (examples/rooms_env.py) by `module:EnvId` through the CLI, inline (no Ray)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROOMS = ROOT / "examples" / "rooms.yaml"
TINY = ["--set", "tree.n_samples=100", "--set", "learner.updates=20", "--set", "learner.eval_every=10",
        "--set", "learner.batch_size=32", "--set", "eval.episodes=2", "--set", "eval.validation_episodes=2",
        "--set", "network.hidden=[32]"]


def rrt_ray(*args, pythonpath: str | None, cwd):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "RAY_ADDRESS")}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    return subprocess.run([sys.executable, "-m", "rrt_ray", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=300)


def test_rooms_by_module_id_inline(tmp_path):
    out = tmp_path / "run"
    path = os.pathsep.join([str(ROOT / "examples"), str(ROOT)])  # this checkout's rrt_ray, whatever is installed
    proc = rrt_ray("run", str(ROOMS), *TINY, "--out", str(out), pythonpath=path, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "rooms_env:Rooms-v0" and set(summary["arms"]) == {"rrt", "fixed_buffer", "dqn"}
    assert summary["arms"]["rrt"]["env_steps_by_phase"] == {"tree": 100}  # classic RRT: no guide pool
    assert "| rrt |" in proc.stdout
    # its policies score again the same, and an env with no rgb_array render says so in one line
    ev = rrt_ray("eval", str(out), "--arm", "rrt", pythonpath=path, cwd=tmp_path)
    assert ev.returncode == 0 and "reproduced exactly" in ev.stdout, ev.stderr[-3000:]
    drawn = rrt_ray("eval", str(out), "--render", str(tmp_path / "x.png"), pythonpath=path, cwd=tmp_path)
    assert drawn.returncode == 2 and drawn.stderr.count("\n") == 1 and "has no rgb_array render mode" in drawn.stderr
    assert not (tmp_path / "x.png").exists()


def test_a_module_not_on_the_path_is_one_line(tmp_path):
    proc = rrt_ray("run", str(ROOMS), "--print-config", pythonpath=None, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["rrt-ray: error: env.id='rooms_env:Rooms-v0': cannot import module 'rooms_env' (No module "
                     "named 'rooms_env'); it must be importable in every process: installed, or on PYTHONPATH / "
                     "the Ray job's working_dir"]
