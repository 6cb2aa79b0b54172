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
    proc = rrt_ray("run", str(ROOMS), *TINY, "--out", str(out), pythonpath=str(ROOT / "examples"), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "rooms_env:Rooms-v0" and set(summary["arms"]) == {"rrt", "fixed_buffer", "dqn"}
    assert summary["arms"]["rrt"]["env_steps_by_phase"] == {"tree": 100}  # classic RRT: no guide pool
    assert "| rrt |" in proc.stdout


def test_a_module_not_on_the_path_is_one_line(tmp_path):
    proc = rrt_ray("run", str(ROOMS), "--print-config", pythonpath=None, cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines == ["rrt-ray: error: env.id='rooms_env:Rooms-v0': cannot import module 'rooms_env' (No module "
                     "named 'rooms_env'); it must be importable in every process: installed, or on PYTHONPATH / "
                     "the Ray job's working_dir"]
