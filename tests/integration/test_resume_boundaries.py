"""A resume at every arm and phase boundary leaves the run as an uninterrupted one would have left it.

The reference is one uninterrupted 3-arm run (paper mode, inline, every stream seeded). Each case cuts a copy
of it short at a boundary, either in-process (an exception raised from the evaluation that opens the next
phase: as if the process died right there) or as a real CLI process sent SIGKILL, SIGINT or SIGTERM once the
boundary has been passed, then resumes it with `rrt-ray run --resume`. evaluations.csv, summary.json, the
buffers and the policy files must match the reference, wall times apart.
"""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rrt_ray.arms.run import run
from rrt_ray.config import build_config
from tests.conftest import cli_main

REPO = Path(__file__).resolve().parents[2]

TINY_PAPER = {
    "run.arms": ["rrt", "fixed_buffer", "dqn"], "run.progress": False, "network.hidden": [16, 16],
    "learner.batch_size": 32, "learner.updates": 60, "learner.eval_every": 20, "guide.pool_size": 200,
    "tree.n_samples": 300, "eval.episodes": 3, "eval.validation_episodes": 2,
}
BOUNDARIES = {  # name -> the (arm, phase) whose first evaluation comes just after the boundary
    "after-guide": ("rrt", "fresh"),
    "after-rrt": ("fixed_buffer", "train"),
    "after-fixed_buffer": ("dqn", "train"),
    "after-dqn": None,  # the run finished: a resume of a finished run must change nothing
}
WALL = {"wall_s"}


class Cut(Exception):
    pass


def cut_at(arm_phase):
    def on_row(row):
        if (row["arm"], row["phase"]) == arm_phase:
            raise Cut

    return on_row


def read_csv(run_dir: Path) -> list[dict]:
    with open(run_dir / "evaluations.csv", newline="") as fh:
        return [{k: v for k, v in row.items() if k not in WALL} for row in csv.DictReader(fh)]


def read_summary(run_dir: Path) -> dict:
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in WALL}
        return x

    return strip(json.loads((run_dir / "summary.json").read_text()))


def read_buffers(run_dir: Path, folder: str = "buffers") -> dict:
    out = {}
    for path in sorted((run_dir / folder).glob("*.npz")):
        with np.load(path, allow_pickle=False) as z:
            out[path.stem] = {k: z[k] for k in z.files}
    return out


def assert_same_run(reference: Path, resumed: Path) -> None:
    assert read_csv(resumed) == read_csv(reference)
    assert read_summary(resumed) == read_summary(reference)
    for folder in ("buffers", "policies"):
        ref, got = read_buffers(reference, folder), read_buffers(resumed, folder)
        assert sorted(got) == sorted(ref) == ["dqn", "fixed_buffer", "rrt"]
        for arm in ref:
            assert sorted(got[arm]) == sorted(ref[arm])
            for key in ref[arm]:
                np.testing.assert_array_equal(ref[arm][key], got[arm][key], err_msg=f"{folder}/{arm}.{key}")
    summary = json.loads((resumed / "summary.json").read_text())
    # the run's clock goes on across a resume: never less than the time its arms took
    assert summary["wall_s"] >= sum(a["wall_s"] for a in summary["arms"].values()) - 0.05


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "run"
    run(build_config({}, TINY_PAPER), out)
    return out


@pytest.mark.parametrize("boundary", list(BOUNDARIES))
def test_resume_in_process_at_every_boundary(reference, tmp_path, boundary):
    cfg = build_config({}, TINY_PAPER)
    out = tmp_path / "cut"
    if BOUNDARIES[boundary] is None:
        run(cfg, out)
    else:
        with pytest.raises(Cut):
            run(cfg, out, on_row=cut_at(BOUNDARIES[boundary]))
    run(cfg, None, resume=out)
    assert_same_run(reference, out)


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "rrt_ray", "run", *args]


def _passed(out: Path, boundary: str) -> bool:
    """The boundary lies behind the run: the next phase has written its first row (or the run is done)."""
    nxt = BOUNDARIES[boundary]
    if nxt is None:
        return (out / "summary.json").exists()
    try:
        text = (out / "evaluations.csv").read_text()
    except FileNotFoundError:
        return False
    # One read, then parse: a DictReader over the live file can take its header from a row flushed mid-read.
    return any((r.get("arm"), r.get("phase")) == nxt for r in csv.DictReader(io.StringIO(text)))


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT", "SIGTERM"])
@pytest.mark.parametrize("boundary", ["after-guide", "after-rrt", "after-fixed_buffer"])
def test_cli_resume_after_a_signal_past_every_arm_boundary(reference, tmp_path, boundary, sig):
    cfg_path = tmp_path / "tiny.yaml"
    cfg_path.write_text(build_config({}, TINY_PAPER).to_yaml())
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    out = tmp_path / "cut"
    proc = subprocess.Popen(_cli(str(cfg_path), "--out", str(out)), cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not _passed(out, boundary) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    if proc.poll() is not None:
        pytest.skip(f"the run finished before the signal could be sent ({boundary})")  # too fast to cut here
    proc.send_signal(getattr(signal, sig))
    err = proc.communicate(timeout=60)[1]
    expected = {"SIGKILL": -signal.SIGKILL, "SIGINT": 130, "SIGTERM": 143}[sig]
    if proc.returncode == 0:
        pytest.skip("the run finished before the signal arrived")
    assert proc.returncode == expected, err[-3000:]
    if sig != "SIGKILL":
        assert f"continue with: rrt-ray run --resume {out}" in err, err[-2000:]
    # the command it names, `rrt-ray run --resume DIR`, in this process: the signal needs a real process, the
    # resume reads only the folder (and a second process start-up per case cost ~4 s)
    assert cli_main("run", "--resume", out) == 0
    assert_same_run(reference, out)
