"""The distributed layer's Ray-free parts: checkpoint files, online mode inline, resume (deterministic)."""

from __future__ import annotations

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
from rrt_ray.runs import checkpoint
from rrt_ray.distributed.ray_pool import restart_seed

REPO = Path(__file__).resolve().parents[2]

TINY_ONLINE = {
    "run.arms": ["rrt"], "run.mode": "online", "run.progress": False, "network.hidden": [32, 32],
    "learner.batch_size": 32, "learner.updates": 300, "learner.eval_every": 100, "learner.gamma": 0.99,
    "tree.n_samples": 600, "tree.temperature": 20.0, "explorer.grow_chunk": 50, "explorer.warmup_steps": 100,
    "explorer.sync_every": 20, "explorer.updates_per_sample": 0.5, "eval.episodes": 5,
}


class Interrupt(Exception):
    pass


def interrupt_at(n_rows: int):
    seen = []

    def on_row(row):
        seen.append(row)
        if len(seen) == n_rows:
            raise Interrupt  # as if the process died right after this evaluation

    return on_row


def load_buffer(run_dir: Path) -> dict[str, np.ndarray]:
    with np.load(run_dir / "buffers" / "rrt.npz", allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def assert_same_buffers(full_dir: Path, resumed_dir: Path) -> None:
    full, resumed = load_buffer(full_dir), load_buffer(resumed_dir)
    for key in full:
        np.testing.assert_array_equal(full[key], resumed[key], err_msg=key)


def test_pack_round_trip_without_pickle(tmp_path):
    rng = np.random.default_rng(3)
    rng.random(5)
    tree = {"forest": {"state": np.arange(6.0).reshape(3, 2), "n_roots": np.array(1)},
            "rng": rng.bit_generator.state, "active": [[4, 2], [7, 1]], "none": None, 3: "int key",
            "rows": [{"eval/return_mean": 9.5, "phase": "online"}]}
    path = tmp_path / "x.npz"
    checkpoint.save_tree(path, tree)
    back = checkpoint.load_tree(path)
    np.testing.assert_array_equal(back["forest"]["state"], tree["forest"]["state"])
    assert back["active"] == [[4, 2], [7, 1]] and back["none"] is None and back["3"] == "int key"
    restored = np.random.default_rng()
    restored.bit_generator.state = back["rng"]
    assert restored.random() == rng.random()
    assert not list(tmp_path.glob("*.tmp"))  # written through a temporary file, then renamed


def test_restart_seeds_are_deterministic_and_distinct():
    seed = np.random.SeedSequence(7).spawn(2)[1]
    draws = [np.random.default_rng(restart_seed(seed, k)).integers(1 << 62) for k in range(3)]
    again = [np.random.default_rng(restart_seed(seed, k)).integers(1 << 62) for k in range(3)]
    assert draws == again and len(set(draws)) == 3
    assert restart_seed(seed, 0) is seed  # the first life keeps the seed spawned from the run seed


@pytest.fixture(scope="module")
def full_online(tmp_path_factory) -> tuple[Path, dict]:
    """One uninterrupted TINY_ONLINE run: checked itself, and the reference the resumed runs must reproduce."""
    return run(build_config({}, TINY_ONLINE), tmp_path_factory.mktemp("full") / "run")


def test_online_inline_counts_every_step(full_online):
    run_dir, summary = full_online
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 700 and arm["env_steps_by_phase"] == {"warmup": 100, "tree": 600}
    assert arm["updates"] == 300
    assert arm["tree"]["tree/transitions"] == 600 and arm["tree"]["tree/reembeds"] >= (300 - 50) // 20  # syncs after the warm-up updates
    assert arm["explorer"]["explorer/weights_lag_max"] >= 0 and "explorer/restarts" in arm["explorer"]
    assert len(load_buffer(run_dir)["action"]) == 700


def test_resume_inline_gives_the_uninterrupted_buffer(full_online, tmp_path, capsys):
    cfg = build_config({}, TINY_ONLINE)
    full = full_online[0]
    with pytest.raises(Interrupt):
        run(cfg, tmp_path / "cut", on_row=interrupt_at(3))  # dies after the 2nd post-start evaluation
    assert (tmp_path / "cut" / "checkpoint" / "rrt.npz").exists()
    _, summary = run(cfg, None, resume=tmp_path / "cut")
    assert "resuming the online loop from its checkpoint at update 100" in capsys.readouterr().err
    assert_same_buffers(full, tmp_path / "cut")
    csv_full = (full / "evaluations.csv").read_text().splitlines()
    csv_cut = (tmp_path / "cut" / "evaluations.csv").read_text().splitlines()
    strip = lambda lines: [",".join(c for i, c in enumerate(l.split(",")) if i != 4) for l in lines]  # noqa: E731
    assert strip(csv_full) == strip(csv_cut)  # same rows, once each (wall_s column aside)
    assert not (tmp_path / "cut" / "checkpoint" / "rrt.npz").exists()  # the arm finished
    # the selected snapshot so far travelled in the loop's checkpoint: the same policy file comes out
    with np.load(full / "policies" / "rrt.npz") as a, np.load(tmp_path / "cut" / "policies" / "rrt.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# best/online's recipe in miniature: state-space forest, guided rollouts with a uniform share, graph targets
# over the growing buffer, the forest policy scored beside the network
TINY_ONLINE_GRAPH = {**TINY_ONLINE, "tree.metric": "euclidean_state", "tree.expand": "all", "tree.revisits": "skip",
                     "tree.temperature": 1.0, "tree.uniform_share": 0.5, "guide.pool_size": 0,
                     "learner.target": "td_graph_bound", "learner.tree_leaf": "lower_bound",
                     "eval.forest_policy": True, "eval.validation_episodes": 5, "network.input_norm": "obs_bounds"}


def test_online_graph_targets_resume_to_the_uninterrupted_run(tmp_path, capsys):
    cfg = build_config({}, TINY_ONLINE_GRAPH)
    full, summary = run(cfg, tmp_path / "full")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 700 and arm["graph"]["graph/covered"] == 700  # the last build saw everything
    assert 2 <= arm["graph"]["graph/builds"] <= 20  # rebuilt as the buffer grew by a quarter, not every merge
    clock = arm["clock"]  # where the driver's time went (inline, waiting for a batch is growing it)
    assert set(clock) == {"explorer/wait_s", "explorer/publish_s", "learner/update_s", "eval/wall_s", "graph/build_s"}
    assert min(clock.values()) >= 0 and clock["learner/update_s"] > 0  # publishing inline can round to 0.0 s
    assert sum(clock.values()) <= arm["wall_s"]
    phases = [r["phase"] for r in summary_rows(full)]
    assert phases.count("forest") == phases.count("online") - 1  # the forest scored at every evaluation with a graph
    with pytest.raises(Interrupt):
        run(cfg, tmp_path / "cut", on_row=interrupt_at(4))
    _, resumed = run(cfg, None, resume=tmp_path / "cut")
    assert "resuming the online loop from its checkpoint" in capsys.readouterr().err
    assert resumed["arms"]["rrt"]["graph"] == arm["graph"]
    assert_same_buffers(full, tmp_path / "cut")
    strip = lambda path: [",".join(c for i, c in enumerate(l.split(",")) if i != 4)  # noqa: E731
                          for l in (path / "evaluations.csv").read_text().splitlines()]
    assert strip(full) == strip(tmp_path / "cut")
    with np.load(full / "policies" / "rrt.npz") as a, np.load(tmp_path / "cut" / "policies" / "rrt.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def summary_rows(run_dir: Path) -> list[dict]:
    import csv
    with open(run_dir / "evaluations.csv") as f:
        return list(csv.DictReader(f))


def test_resume_refuses_a_different_config(tmp_path):
    cfg = build_config({}, TINY_ONLINE)
    with pytest.raises(Interrupt):
        run(cfg, tmp_path / "cut", on_row=interrupt_at(2))
    other = build_config({}, {**TINY_ONLINE, "learner.lr": 3.0e-4})
    with pytest.raises(Exception, match="learner.lr"):
        run(other, None, resume=tmp_path / "cut")


def test_cli_resume_after_sigkill(tmp_path, capsys):
    """The real thing: `rrt-ray run` killed with SIGKILL mid-run, then `rrt-ray run --resume DIR`."""
    cfg_path = tmp_path / "online.yaml"
    overrides = {**TINY_ONLINE, "learner.updates": 1200, "tree.n_samples": 1200, "learner.eval_every": 100}
    cfg = build_config({}, overrides)
    cfg_path.write_text(cfg.to_yaml())
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    out = tmp_path / "cut"
    cli = [sys.executable, "-m", "rrt_ray", "run"]
    proc = subprocess.Popen([*cli, str(cfg_path), "--out", str(out)], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    ckpt = out / "checkpoint" / "rrt.npz"
    deadline = time.time() + 120
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    if proc.poll() is not None:
        pytest.fail(f"run ended before its first checkpoint: {proc.stderr.read().decode()[-2000:]}")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # the resume in this process: the kill needs a real process, the resume reads only the folder
    capsys.readouterr()
    assert cli_main("run", "--resume", out) == 0
    assert "resuming the online loop" in capsys.readouterr().err
    run(cfg, tmp_path / "full")
    assert_same_buffers(tmp_path / "full", out)


TORN_DRIVER = """
import io, os, signal, sys
import numpy as np
from rrt_ray.runs import checkpoint

real, writes = np.savez, []


def savez_then_die(fh, **arrays):  # the 2nd checkpoint write: half its bytes reach the file, then SIGKILL
    writes.append(1)
    if len(writes) == 2:
        buf = io.BytesIO()
        real(buf, **arrays)
        fh.write(buf.getvalue()[: len(buf.getvalue()) // 2])
        fh.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    real(fh, **arrays)


checkpoint.np.savez = savez_then_die
from rrt_ray.cli import main

sys.exit(main(sys.argv[1:]))
"""


def test_cli_resume_after_the_driver_dies_mid_checkpoint_write(full_online, tmp_path, capsys):
    """The driver (the learner's process) SIGKILLed halfway through writing its 2nd checkpoint: the 1st stays whole,
    `rrt-ray run --resume DIR` continues from it and ends with the uninterrupted run's buffer."""
    cfg_path = tmp_path / "online.yaml"
    cfg = build_config({}, TINY_ONLINE)
    cfg_path.write_text(cfg.to_yaml())
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    out = tmp_path / "cut"
    killed = subprocess.run([sys.executable, "-c", TORN_DRIVER, "run", str(cfg_path), "--out", str(out)], cwd=REPO,
                            env=env, capture_output=True, text=True, timeout=300)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    torn = out / "checkpoint" / "rrt.npz.tmp"
    assert torn.exists() and torn.stat().st_size > 0  # the write it died in
    first = checkpoint.load_tree(out / "checkpoint" / "rrt.npz")  # the one before is whole (checksum checked)
    assert int(first["received"]) > 0
    capsys.readouterr()
    assert cli_main("run", "--resume", out) == 0  # in this process: only the kill needs a real one
    assert "resuming the online loop from its checkpoint at update 100" in capsys.readouterr().err
    assert_same_buffers(full_online[0], out)
