"""A plug-in env by `module:EnvId` (examples/rooms_env.py) in every process a run uses: explorer
actors (two), Tune trials (rrt beside rllib_dqn, whose env RLlib builds itself).

Each run is `rrt-ray` as a user runs it: a subprocess with examples/ on PYTHONPATH, its own local Ray
(its own RAY_TMPDIR), ended by process group. The job-submit case is in test_job_submit.py.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ROOMS = ROOT / "examples" / "rooms.yaml"
TINY = {"tree.n_samples": 100, "learner.updates": 20, "learner.eval_every": 10, "learner.batch_size": 32,
        "eval.episodes": 2, "eval.validation_episodes": 2, "network.hidden": [32], "explorer.grow_chunk": 25}

pytestmark = pytest.mark.ray


def sets(overrides: dict) -> list[str]:
    return [a for k, v in overrides.items() for a in ("--set", f"{k}={json.dumps(v)}")]


def rrt_ray(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """`rrt-ray ARGS` with examples/ importable, a private Ray temp dir, whatever it started killed after."""
    tmp = tempfile.mkdtemp(prefix="rrt-pl-", dir="/tmp")  # short: Ray's socket paths
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(PYTHONPATH=os.pathsep.join([str(ROOT / "examples"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep),
               RAY_TMPDIR=tmp, RAY_USAGE_STATS_ENABLED="0")
    proc = subprocess.Popen([sys.executable, "-m", "rrt_ray", *args], cwd=tempfile.gettempdir(), env=env,
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        try:  # whatever its Ray left in the process group
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        shutil.rmtree(tmp, ignore_errors=True)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def test_rooms_by_module_id_on_explorer_actors(tmp_path):
    """Two actors, each a process that imports the module (a single actor takes the same path). Only rrt runs:
    the arm whose actors grow a forest."""
    out = tmp_path / "run"
    proc = rrt_ray("run", str(ROOMS), *sets({**TINY, "explorer.num_actors": 2, "run.arms": ["rrt"]}),
                   "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "rooms_env:Rooms-v0"
    assert set(summary["arms"]) == {"rrt"}
    assert summary["arms"]["rrt"]["tree"]["tree/transitions"] == 100
    assert summary["explorer/restarts"] == 0


def test_rooms_by_module_id_in_a_two_trial_sweep_with_rllib(tmp_path):
    sweep = tmp_path / "rooms_sweep.yaml"
    sweep.write_text(f"base: {ROOMS}\narms: [rrt, rllib_dqn]\nseeds: [0]\nset: {json.dumps(TINY)}\n")
    proc = rrt_ray("sweep", str(sweep), "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summaries = [json.loads(p.read_text()) for p in sorted((tmp_path / "out").glob("rooms_sweep/*/run/summary.json"))]
    assert sorted(a for s in summaries for a in s["arms"]) == ["rllib_dqn", "rrt"]
    assert {s["env"] for s in summaries} == {"rooms_env:Rooms-v0"}
    assert (tmp_path / "out" / "rooms_sweep" / "report" / "report.csv").is_file()


@pytest.fixture
def dotted_rooms(monkeypatch):
    """examples/ importable as `examples.rooms_env`; its registration and modules removed afterwards."""
    import gymnasium as gym

    from rrt_ray.envs import registry

    monkeypatch.syspath_prepend(str(ROOT))
    before, ours = set(gym.registry), dict(registry._REGISTRY)
    yield "examples.rooms_env:Rooms-v0"
    for key in set(gym.registry) - before:
        del gym.registry[key]
    registry._REGISTRY.clear()
    registry._REGISTRY.update(ours)
    registry._CHECKED.clear()
    for name in ("examples.rooms_env", "examples"):
        sys.modules.pop(name, None)


def test_rllib_gets_a_creator_that_imports_the_module(dotted_rooms):
    """RLlib reads an env id with a dot in it as a class path: a module id goes to RLlib as a registered
    creator, which imports the module (here one with a dot in its name) wherever RLlib builds the env."""
    from ray.tune.registry import ENV_CREATOR, _global_registry

    from rrt_ray.arms.rllib import baseline as rb
    from rrt_ray.config import build_config

    cfg = build_config({"env": {"id": dotted_rooms}})
    name, env_config = rb._env(cfg)
    assert name != cfg.env.id and env_config == {}
    env = _global_registry.get(ENV_CREATOR, name)({})
    assert env.spec.id == "Rooms-v0" and env.spec.max_episode_steps == 100
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,)
    assert rb.to_rllib(cfg).env == name
    assert rb._env(build_config({}))[0] == "CartPole-v1"  # a plain Gymnasium id still goes through as it is
