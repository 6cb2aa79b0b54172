"""`rrt-ray demo` through a subprocess on a tiny demo file: one table, its first line naming the winner."""

import json
import subprocess
import sys

import yaml

TINY = {"tree.n_samples": None, "learner.updates": 20, "learner.eval_every": 10, "learner.batch_size": 32, "eval.episodes": 3,
        "eval.validation_episodes": 2, "network.hidden": [32]}


def demo(*args, cwd):
    return subprocess.run([sys.executable, "-m", "rrt_ray", "demo", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_demo_runs_each_config_once_and_prints_one_table(tmp_path):
    spec = {"name": "tiny", "seed": 1, "env_steps": 300, "entries": [
        {"label": "rrt (quick)", "config": "cartpole_quick", "arm": "rrt", "set": {**TINY, "guide.pool_size": 200}},
        {"label": "dqn", "config": "cartpole_quick", "arm": "dqn", "set": {**TINY, "guide.pool_size": 200}},
        {"label": "rrt (no guide)", "config": "cartpole_quick", "arm": "rrt",
         "set": {**TINY, "guide.pool_size": 0, "tree.metric": "euclidean_state"}}]}
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(spec))
    proc = demo("tiny.yaml", "--out", "out", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert " won: " in lines[0] or lines[0].startswith("tie: ")
    assert lines[0].endswith(" at 300 env steps")
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| entry")]
    assert [r.split(" | ")[0][2:] for r in rows] == ["rrt (quick)", "dqn", "rrt (no guide)"]
    assert all(" | 300 | " in r for r in rows)  # one budget, every phase counted
    # entries sharing a config and its overrides ran as one run; the second run of that config has its own folder
    runs = sorted(p.name for p in (tmp_path / "out").iterdir() if p.is_dir())
    assert runs == ["cartpole_quick", "cartpole_quick-2"]
    first = json.loads((tmp_path / "out" / "cartpole_quick" / "summary.json").read_text())
    assert list(first["arms"]) == ["rrt", "dqn"] and first["seed"] == 1
    assert (tmp_path / "out" / "demo.md").read_text().splitlines()[0] == lines[0]


def test_a_bad_demo_file_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump({"env_steps": 300, "entries": [
        {"label": "a", "config": "cartpole_quick", "arm": "rrt"}, {"label": "b", "config": "cartpole_quick",
                                                                    "arm": "no_such_arm"}]}))
    proc = demo("bad.yaml", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "entries.1.arm" in lines[0] and "'rrt'" in lines[0]
    assert not (tmp_path / "results").exists()


def test_the_shipped_demo_is_checked_before_it_runs():
    """configs/demo.yaml resolves every entry's config at one budget (nothing is run here)."""
    from rrt_ray.arms.demo import configs, load_demo

    demo_file = load_demo("demo")
    planned = configs(demo_file)
    assert demo_file.env_steps == 5000 and [e.label for _, _, es in planned for e in es][0] == "rrt (best recipe)"
    for cfg, _, _ in planned:
        assert cfg.run.seed == demo_file.seed and cfg.run.env_steps == 5000
        assert cfg.tree.n_samples + cfg.guide.pool_size == 5000 and cfg.baselines.dqn_env_steps == 5000
