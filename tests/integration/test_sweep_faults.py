"""Trial faults: a trial whose process dies resumes from its last Tune checkpoint with the same totals;
an interrupted sweep continues with `rrt-ray sweep --resume`. Each sweep that is killed or interrupted runs as a
real CLI process with its own local Ray, which the test ends by process group (never `ray stop`); the resume runs
`rrt-ray sweep --resume` in the test process."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import cli_main

ROOT = Path(__file__).resolve().parents[2]
TINY = ("learner.updates: 120, learner.eval_every: 10, learner.batch_size: 32, guide.pool_size: 200,"
        " tree.n_samples: 300, eval.episodes: 3, network.hidden: [32], explorer.warmup_steps: 50,"
        " explorer.grow_chunk: 10")
# a checkpoint every 50 updates (each copies the run's state into a Tune checkpoint), 3 validation episodes
LONGER = (TINY.replace("learner.updates: 120", "learner.updates: 1500").replace("tree.n_samples: 300", "tree.n_samples: 1450")
          .replace("learner.eval_every: 10,", "learner.eval_every: 50,") + ", eval.validation_episodes: 3")


def start_sweep(sweep_file: Path, out: Path, *extra: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return subprocess.Popen([sys.executable, "-m", "rrt_ray", "sweep", str(sweep_file), "--out", str(out),
                             "--no-report", *extra], cwd=ROOT, env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    finally:
        try:  # whatever the sweep's Ray left in its process group
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    return proc.returncode, out


def wait_for(predicate, timeout: float, proc: subprocess.Popen):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = predicate()
        if value:
            return value
        assert proc.poll() is None, proc.stdout.read()[-3000:]
        time.sleep(0.5)
    raise AssertionError("timed out")


def last_result(trial_dir: Path) -> dict | None:
    lines = (trial_dir / "result.json").read_text().strip().splitlines() if (trial_dir / "result.json").exists() else []
    return json.loads(lines[-1]) if lines else None


@pytest.mark.ray
def test_trial_killed_twice_resumes_from_its_tune_checkpoint_with_the_same_totals(tmp_path):
    """The trial's worker process is SIGKILLed, and then its retry too: each retry continues from the latest
    Tune checkpoint (max_failures 2), and the totals are those of an uninterrupted run."""
    sweep_file = tmp_path / "online.yaml"
    sweep_file.write_text(f"base: {ROOT / 'configs/cartpole_online.yaml'}\narms: [rrt_online]\nseeds: [0]\n"
                          f"set: {{{LONGER}}}\nmax_failures: 2\n")
    out = tmp_path / "out"
    proc = start_sweep(sweep_file, out)
    killed: list[dict] = []

    def checkpointed_trial():
        for trial in (out / "online").glob("*_arm=*"):
            result = last_result(trial)
            # past the warm-up by two checkpoints (50 updates apart): should Tune not have persisted the latest one
            # yet, the retry's is still inside the online loop, and resumes it rather than start it over
            if (result and result.get("updates", 0) >= 200 + 300 * len(killed) and list(trial.glob("checkpoint_*"))
                    and all(result["pid"] != k["pid"] for k in killed)):  # a life not killed yet, checkpointed
                return trial, result
        return None

    for _ in range(2):
        trial, result = wait_for(checkpointed_trial, 240, proc)
        os.kill(result["pid"], signal.SIGKILL)  # the trial's worker process dies mid-run
        killed.append(result)
    code, log = finish(proc, 300)
    assert code == 0, log[-3000:]
    assert (trial / "error.txt").exists(), log[-3000:]  # Tune saw the failures...
    lives = {json.loads(line)["pid"] for line in (trial / "result.json").read_text().splitlines()}
    assert len(lives) == 3, lives  # ...ran it three times, each retry in a new process...
    assert log.count("resuming the online loop from its checkpoint") == 2, log[-3000:]  # ...from a checkpoint...
    summary = json.loads((trial / "run" / "summary.json").read_text())  # ...and the last retry finished it

    # the uninterrupted run, inline in this process (`rrt-ray run`'s own path, its --set parsing included): only
    # the trial's process deaths are the point here, not a second process start-up
    from rrt_ray.arms.run import run
    from rrt_ray.config import load_config

    direct = tmp_path / "direct"
    overrides = ["run.mode=online", "run.arms=[rrt]", "run.seed=0",
                 *[f"{kv.split(':')[0].strip()}={kv.split(':', 1)[1].strip()}" for kv in LONGER.split(", ")]]
    run(load_config(ROOT / "configs/cartpole_online.yaml", overrides), direct)
    want = json.loads((direct / "summary.json").read_text())["arms"]["rrt"]
    got = summary["arms"]["rrt"]
    for key in ("env_steps", "env_steps_by_phase", "updates"):
        assert got[key] == want[key], key
    # the policy file of the twice-resumed trial is the snapshot its summary selected
    from rrt_ray.evaluation.policy import read_policy

    kept = read_policy(trial / "run" / got["policy_path"]).header["selected"]
    assert (kept["updates"], kept["test_mean"]) == (got["selected_updates"], got["selected_eval_mean"])


@pytest.mark.ray
def test_interrupted_sweep_continues_with_resume(ray_local, tmp_path):
    sweep_file = tmp_path / "three.yaml"
    # long enough (≈ 10 s a trial) that the interrupt always lands while trials are left: the test must fail
    # if Ctrl-C did nothing, so no clause may accept a sweep that finished on its own
    slow = TINY.replace("learner.updates: 120", "learner.updates: 1500").replace("eval_every: 10,", "eval_every: 100,")
    sweep_file.write_text(f"base: {ROOT / 'configs/cartpole_quick.yaml'}\nname: three\narms: [fixed_buffer]\n"
                          f"seeds: [0, 1, 2]\nset: {{{slow}}}\n")
    out = tmp_path / "out"
    proc = start_sweep(sweep_file, out)
    wait_for(lambda: sorted((out / "three").glob("*/run/summary.json")), 240, proc)
    proc.send_signal(signal.SIGINT)  # Ctrl-C: Tune saves the experiment state and stops
    code, log = finish(proc, 120)
    assert code == 130, log[-3000:]
    assert f"continue with: rrt-ray sweep {sweep_file} --out {out} --no-report --resume" in log, log[-3000:]
    done_before = {p: p.stat().st_mtime for p in sorted((out / "three").glob("*/run/summary.json"))}
    assert 1 <= len(done_before) < 3, f"{len(done_before)} trials finished: the interrupt did not stop the sweep"

    # the command it names, in this process on the tier's Ray: the interrupt needed a process of its own, the
    # resume reads only the experiment folder (a second process start-up with its own Ray cost ~10 s)
    assert cli_main("sweep", sweep_file, "--out", out, "--no-report", "--resume") == 0
    summaries = sorted((out / "three").glob("*/run/summary.json"))
    assert len(summaries) == 3
    for path, mtime in done_before.items():
        assert path.stat().st_mtime == mtime  # finished trials were not run again
    assert sorted(json.loads(p.read_text())["seed"] for p in summaries) == [0, 1, 2]
