"""The CLI through a subprocess with a tiny budget (CleanRL-style smoke test)."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--set", "learner.updates=20", "--set", "learner.eval_every=10", "--set", "learner.batch_size=32",
        "--set", "guide.pool_size=200", "--set", "tree.n_samples=100", "--set", "eval.episodes=3",
        "--set", "network.hidden=[32]"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny `rrt-ray run` of the quick config, shared: its files are checked below, and it is the first of
    the two runs test_same_config_same_numbers compares."""
    out = tmp_path_factory.mktemp("tiny") / "run"
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "run", str(ROOT / "configs/cartpole_quick.yaml"),
                           *TINY, "--out", str(out)], capture_output=True, text=True, timeout=300)
    return proc, out


def evaluation_rows(out):
    with open(out / "evaluations.csv") as fh:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(fh)]


def test_run_writes_config_csv_summary_and_buffers(tiny_run):
    proc, out = tiny_run
    assert proc.returncode == 0, proc.stderr
    assert "| rrt |" in proc.stdout and "| dqn |" in proc.stdout
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["learner"]["updates"] == 20 and saved["network"]["hidden"] == [32]
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["arms"]) == {"rrt", "fixed_buffer", "dqn"}
    rrt = summary["arms"]["rrt"]
    assert rrt["env_steps_by_phase"] == {"guide_pool": 200, "tree": 100} and rrt["env_steps"] == 300
    assert rrt["tree"]["tree/transitions"] == 100
    rows = (out / "evaluations.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3 * 3 + 3  # header; guide, fresh, fixed, dqn: evaluations at 0, 10, 20
    for arm in ("rrt", "fixed_buffer", "dqn"):
        assert (out / "buffers" / f"{arm}.npz").is_file()


def test_help_lists_commands():
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0 and "run" in proc.stdout


def test_version():
    import rrt_ray

    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout == f"rrt-ray {rrt_ray.__version__}\n"


def test_same_config_same_numbers(tiny_run, tmp_path):
    """Fixed seeds make a run repeatable: every evaluation row matches (wall time aside)."""
    first_proc, first = tiny_run
    assert first_proc.returncode == 0, first_proc.stderr
    out = tmp_path / "again"
    subprocess.run([sys.executable, "-m", "rrt_ray", "run", str(ROOT / "configs/cartpole_quick.yaml"), *TINY,
                    "--out", str(out)], check=True, capture_output=True, timeout=300)
    assert evaluation_rows(first) == evaluation_rows(out)


def test_learning_options_run_end_to_end(tmp_path):
    """The learning options through the CLI: no guide, expand all, graph bound with lower-bound leaves, clipping,
    scaled inputs."""
    out = tmp_path / "opts"
    opts = ["--set", "run.arms=[rrt,fixed_buffer]", "--set", "env.id=MountainCar-v0", "--set", "guide.pool_size=0",
            "--set", "tree.metric=euclidean_state", "--set", "tree.expand=all", "--set", "tree.n_roots=3",
            "--set", "learner.target=td_graph_bound", "--set", "learner.tree_leaf=lower_bound",
            "--set", "learner.clip_targets=true", "--set", "eval.validation_episodes=2",
            "--set", "network.input_norm=obs_bounds"]
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "run", str(ROOT / "configs/cartpole_quick.yaml"),
                           *TINY, *opts, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rrt = json.loads((out / "summary.json").read_text())["arms"]["rrt"]
    assert rrt["env_steps_by_phase"] == {"tree": 100} and rrt["env_steps"] == 100  # no guide: the tree's steps only
    assert rrt["tree"]["tree/roots"] == 3 and rrt["tree"]["tree/branching_mean"] > 2.0  # 3 actions per expanded node
    assert "selected_eval_mean" in rrt


def test_cosine_metric_without_guide_is_refused(tmp_path):
    out = tmp_path / "bad"
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "run", str(ROOT / "configs/cartpole_quick.yaml"),
                           "--set", "guide.pool_size=0", "--out", str(out)], capture_output=True, text=True)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "guide.pool_size=0" in proc.stderr and not out.exists()


def test_search_options_run_end_to_end(tmp_path):
    """The search options through the CLI: the k-d tree index, a lockstep batch."""
    out = tmp_path / "kdtree"
    opts = ["--set", "run.arms=[rrt]", "--set", "tree.search=kdtree", "--set", "tree.rollout_batch=4",
            "--set", "eval.validation_episodes=2"]
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "run", str(ROOT / "configs/cartpole_quick.yaml"),
                           *TINY, *opts, "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    tree = json.loads((out / "summary.json").read_text())["arms"]["rrt"]["tree"]
    assert tree["tree/transitions"] == 100


def test_cartpole_failures_benchmark_reads_a_run(tiny_run, tmp_path):
    """benchmarks/cartpole_failures.py on the tiny run: every test episode is played, each failure has a cause,
    and the buffer's terminations split into the two causes; a run of another env is refused in one line, exit 2."""
    import shutil

    import numpy as np

    proc, out = tiny_run
    assert proc.returncode == 0, proc.stderr
    bench = subprocess.run([sys.executable, str(ROOT / "benchmarks/cartpole_failures.py"), str(out), "--arm", "dqn",
                            "--json"], capture_output=True, text=True, timeout=300)
    assert bench.returncode == 0, bench.stderr
    got = json.loads(bench.stdout)
    assert got["arm"] == "dqn" and got["episodes"] == 3 and len(got["failures"]) <= 3
    assert all(f["cause"] in ("track", "pole") and f["step"] >= 1 for f in got["failures"])
    buffer = np.load(out / "buffers" / "dqn.npz")
    b = got["buffer"]
    assert b["transitions"] == len(buffer["obs"])
    assert b["terminated_by_track"] + b["terminated_by_pole"] == int(buffer["terminated"].sum()) > 0
    other = tmp_path / "acrobot"
    shutil.copytree(out, other)
    cfg = yaml.safe_load((other / "config.yaml").read_text())
    cfg["env"]["id"] = "Acrobot-v1"
    (other / "config.yaml").write_text(yaml.safe_dump(cfg))
    refused = subprocess.run([sys.executable, str(ROOT / "benchmarks/cartpole_failures.py"), str(other)],
                             capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and refused.stdout == ""
    assert refused.stderr.strip().endswith("env.id='Acrobot-v1'; this diagnostic reads CartPole-v1 runs only")


def test_ideal_pool_benchmark_runs(tmp_path):
    """benchmarks/ideal_pool.py (the data-or-learner diagnostic) end to end at a tiny size."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/ideal_pool.py"), str(ROOT / "configs/best/mountaincar.yaml"),
                           "--states", "50", "--set", "learner.updates=10", "--set", "learner.eval_every=5",
                           "--set", "eval.episodes=2", "--set", "eval.validation_episodes=2", "--set", "network.hidden=[16]"],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "ideal pool of 150 transitions" in proc.stdout and proc.stdout.count("updates") == 4  # header + 0, 5, 10


def test_fourrooms_views_benchmark_runs():
    """benchmarks/fourrooms_views.py at a tiny size: its labels reach the goal (checked before training), then one
    row per view with rates in [0, 1]."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/fourrooms_views.py"), "--layouts", "1",
                           "--updates", "5", "--batch", "64", "--test-layouts", "2"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = [line.split("|")[1:-1] for line in proc.stdout.splitlines() if line.startswith(("| planes |", "| ego |"))]
    assert [r[0].strip() for r in rows] == ["planes", "ego"]
    assert all(0.0 <= float(r[i]) <= 1.0 for r in rows for i in (4, 5, 6))


def test_inert_actions_benchmark_runs():
    """benchmarks/inert_actions.py at a tiny FourRooms budget: a row per rate, every env step counted, and skipping
    the inert actions (rate 0) leaves fewer children equal to their parent than stepping them all (rate 1)."""
    pytest.importorskip("minigrid")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/inert_actions.py"), "--steps", "3000",
                           "--rates", "1", "0", "--inert-actions", "declared", "learnt"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = [line.split("|")[1:-1] for line in proc.stdout.splitlines() if line.startswith(("| declared |", "| learnt |"))]
    assert [(r[0].strip(), r[1].strip()) for r in rows] == [("declared", "1"), ("declared", "0"), ("learnt", "1"),
                                                            ("learnt", "0")]
    assert all(r[2].strip() == "3,000" for r in rows)
    loops = [float(r[6].strip().rstrip("%")) for r in rows]
    assert loops[1] < loops[0] and loops[3] < loops[2]  # (forward into a wall is the one self-loop left)


def test_tree_growth_benchmark_runs():
    """benchmarks/tree_growth.py at tiny sizes: the growth table (both searches, two batch sizes) and the
    alternating marginal-cost table, whose ratios are positive numbers."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks/tree_growth.py"), "--sizes", "200", "400",
                           "--envs", "MountainCar-v0", "--batches", "1", "4", "--searches", "exact", "kdtree",
                           "--rounds", "1", "--chunk", "100"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    rows = [line for line in proc.stdout.splitlines() if line.startswith("| MountainCar-v0 |")]
    assert len(rows) == 2 * 2 * 2 + 2  # search x batch x size, then one marginal row per batch
    marginal = [r.split("|")[1:-1] for r in rows[-2:]]
    assert [m[1].strip() for m in marginal] == ["1", "4"] and all(float(m[-1]) > 0 for m in marginal)
    assert "recall vs the exact float32 scan" in proc.stdout


def test_best_default_on_a_grid_env_runs_its_grid_rule_and_resumes_it_unchanged(tmp_path):
    """`rrt-ray run best/default` on DoorKey-5x5 with a tiny budget: the saved config holds the grid rule's keys
    (the egocentric view, graph targets, the margin's ties, the inert actions' rate) with a --set one kept, and an
    empty overlay; `--resume` of the finished run leaves its evaluation rows as they were."""
    pytest.importorskip("minigrid")
    out = tmp_path / "run"
    args = [sys.executable, "-m", "rrt_ray", "run", "best/default", "--set", "env.id=MiniGrid-DoorKey-5x5-v0",
            "--set", "run.env_steps=1500", "--set", "run.arms=[rrt]", "--set", "learner.updates=20",
            "--set", "learner.eval_every=10", "--set", "learner.batch_size=32", "--set", "network.hidden=[32]",
            "--set", "eval.episodes=3", "--set", "eval.validation_episodes=3", "--set", "learner.margin_ties=false",
            "--set", "run.progress=false"]
    proc = subprocess.run([*args, "--out", str(out)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["network"]["input_features"] == "egocentric" and saved["learner"]["target"] == "graph"
    assert saved["learner"]["margin_weight"] == 1.0 and saved["tree"]["inert_try_rate"] == 0.125
    assert saved["learner"]["margin_ties"] is False and saved["run"]["on_grid_observation"] == {}
    before = (out / "evaluations.csv").read_bytes()
    again = subprocess.run([sys.executable, "-m", "rrt_ray", "run", "--resume", str(out)], capture_output=True,
                           text=True, timeout=300, cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert (out / "evaluations.csv").read_bytes() == before
    assert yaml.safe_load((out / "config.yaml").read_text()) == saved
