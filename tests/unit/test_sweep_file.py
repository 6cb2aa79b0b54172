"""Sweep files: expansion into trials, and one-line errors with exit code 2 (no Ray started)."""

import subprocess
import sys
from pathlib import Path

import pytest

from rrt_ray.config import ConfigError
from rrt_ray.tune.sweep import load_sweep, trial_overrides

ROOT = Path(__file__).resolve().parents[2]


def write(tmp_path, text):
    p = tmp_path / "s.yaml"
    p.write_text(f"base: {ROOT / 'configs/cartpole_quick.yaml'}\n" + text)
    return p


def test_tree_axes_multiply_only_tree_arms(tmp_path):
    sweep, base, trials = load_sweep(write(tmp_path, "arms: [rrt, dqn, rrt_online]\nseeds: [0, 1]\n"
                                                     "grid: {tree.rollout_k: [1, 5, 20], learner.lr: [1.0e-3, 3.0e-4]}\n"))
    per_arm = {a: sum(t["arm"] == a for t in trials) for a in ("rrt", "dqn", "rrt_online")}
    assert per_arm == {"rrt": 12, "dqn": 4, "rrt_online": 12}
    online = next(t for t in trials if t["arm"] == "rrt_online")
    assert trial_overrides(online)["run.mode"] == "online" and trial_overrides(online)["run.arms"] == ["rrt"]


def test_budget_axis_multiplies_every_arm(tmp_path):
    _, _, trials = load_sweep(write(tmp_path, "arms: [rrt, fixed_buffer]\ngrid: {tree.n_samples: [100, 200]}\n"))
    assert len(trials) == 4


def test_repo_sweep_files_validate():
    for path in sorted((ROOT / "configs/sweeps").glob("*.yaml")):
        sweep, _, trials = load_sweep(path)
        assert trials, path


@pytest.mark.parametrize("text, message", [
    ("arms: [rrt, ppo]\n", r"arms.1='ppo': unknown arm \(allowed: rrt, rrt_online, fixed_buffer, dqn, rllib_dqn, rllib_rrt, sb3_dqn\)"),
    ("arms: [rrt]\ngrid: {tree.rollout_k: [5, 0]}\n", r"sweep trial .*rollout_k=0.*: tree.rollout_k=0: Input should be greater than or equal to 1"),
    ("arms: [rrt]\ngrid: {tree.rollout_k: 5}\n", r"grid.tree.rollout_k=5: Input should be a valid list"),
    ("arms: [rrt]\ngird: {tree.rollout_k: [5]}\n", r"gird: unknown sweep key \(allowed: .*grid"),
    ("arms: [rrt]\ngrid: {tree.rolout_k: [5]}\n", r"tree.rolout_k: unknown key"),
    ("arms: [rrt]\nsearch: {learner.lr: {normal: [0, 1]}}\n", r"search.learner.lr=.*: one of choice, uniform, loguniform, randint"),
])
def test_sweep_errors_are_one_line(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=message):
        load_sweep(path)
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "sweep", str(path), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and proc.stderr.startswith("rrt-ray: error: ")
    assert not (tmp_path / "out").exists()


def test_a_sweep_file_is_checked_before_ray_or_torch_is_imported(tmp_path):
    """Every check of the file, the trials' sizes last, runs on the config alone: a bad file costs no Ray import
    (ray.tune alone is ~4 s) and no torch."""
    path = write(tmp_path, "arms: [dqn]\ngrid: {baselines.dqn_buffer_capacity: [100, 1000000000000]}\n")
    code = ("import sys\nfrom rrt_ray import cli\ntry:\n    cli.main(sys.argv[1:])\nexcept SystemExit as exit_:\n"
            "    print(exit_.code, sorted(m for m in ('ray', 'ray.tune', 'torch') if m in sys.modules))\n")
    proc = subprocess.run([sys.executable, "-c", code, "sweep", str(path), "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert proc.stdout.strip() == "2 []", proc.stdout + proc.stderr
    assert "dqn_buffer_capacity=1000000000000: the run would need ~" in proc.stderr


def test_a_sweep_starts_continues_or_is_refused_by_what_its_folder_holds(tmp_path):
    """Fresh into a folder that holds the same sweep would mix two grids' trials (the report counts both): refused,
    like --resume with nothing to continue; --auto-resume (resume="auto") picks whichever applies."""
    from rrt_ray.config import ConfigError
    from rrt_ray.tune.tuner import resumes

    experiment = tmp_path / "s"
    assert resumes(tmp_path, "s", False) is False
    assert resumes(tmp_path, "s", "auto") is False
    with pytest.raises(ConfigError, match="no earlier sweep 's'"):
        resumes(tmp_path, "s", True)
    experiment.mkdir()
    (experiment / "tuner.pkl").write_bytes(b"")
    assert resumes(tmp_path, "s", True) is True
    assert resumes(tmp_path, "s", "auto") is True
    with pytest.raises(ConfigError, match="already holds a sweep 's'.*--resume"):
        resumes(tmp_path, "s", False)


def test_unfinished_counts_the_trials_tune_never_created(tmp_path):
    """A Ctrl-C between two trials leaves a grid of the finished ones only (Tune creates a trial when it can start
    it): the trials not begun are unfinished too, so the sweep exits 130, never 0 on a partial grid."""
    from types import SimpleNamespace

    from rrt_ray.tune.tuner import trial_count, unfinished

    def trial(name, summary=False, error=None):
        (tmp_path / name / "run").mkdir(parents=True)
        if summary:
            (tmp_path / name / "run" / "summary.json").write_text("{}")
        return SimpleNamespace(path=str(tmp_path / name), error=error)

    finished, failed, started = trial("a", summary=True), trial("b", error=RuntimeError()), trial("c")
    assert unfinished([finished], 3) == 2  # two trials never created
    assert unfinished([finished, failed, started], 3) == 1  # a failure ended; a started one did not
    assert unfinished([finished, failed], 2) == 0
    sweep_file = tmp_path / "s.yaml"
    sweep_file.write_text(f"base: {ROOT / 'configs/cartpole_quick.yaml'}\narms: [rrt, dqn]\nseeds: [0, 1, 2]\n"
                          "grid: {tree.rollout_k: [1, 5]}\n")
    assert trial_count(str(sweep_file)) == 2 * 3 + 3  # rrt x K x seeds, dqn x seeds (K multiplies tree arms only)
