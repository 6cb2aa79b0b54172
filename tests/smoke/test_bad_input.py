"""Every bad input a user can give the CLI: exit 2, one `rrt-ray: error:` line on stderr naming the field or
file, no traceback, and the folder byte-for-byte as it was (nothing written, nothing destroyed).

Each case runs `rrt_ray.cli.main` in this process (`cli_main`, tests/smoke/conftest.py: one import of torch for
the whole table, not one per case) from a scratch folder (so a default `results/` would show up in the hash); a
few cases, one per command path, also run as `python -m rrt_ray` in a subprocess, where an import-time warning or
a stray print would show on the real stderr.
Resume cases start from a copy of one real finished run whose checkpoint is then damaged.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--set", "learner.updates=20", "--set", "learner.eval_every=10", "--set", "learner.batch_size=32",
        "--set", "guide.pool_size=200", "--set", "tree.n_samples=100", "--set", "eval.episodes=3",
        "--set", "eval.validation_episodes=0", "--set", "network.hidden=[16]"]
QUICK = str(ROOT / "configs/cartpole_quick.yaml")


def cli(*argv, cwd, timeout=120):
    return subprocess.run([sys.executable, "-m", "rrt_ray", *map(str, argv)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


def tree_hash(folder: Path) -> dict[str, str]:
    """Every path under folder -> a digest of its bytes ('dir' for folders)."""
    return {p.relative_to(folder).as_posix(): ("dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*"))}


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """One real, finished run (the dqn arm, tiny budget), with an online-loop checkpoint file beside it."""
    out = tmp_path_factory.mktemp("finished") / "run"
    proc = cli("run", QUICK, *TINY, "--set", "run.arms=[dqn]", "--out", out, cwd=out.parent, timeout=300)
    assert proc.returncode == 0, proc.stderr
    from rrt_ray.runs import checkpoint

    checkpoint.save_tree(out / "checkpoint" / "rrt.npz", {"learner": np.arange(64, dtype=np.uint8),
                                                           "rows": [{"updates": 10}], "received": 5})
    return out


# -- how each case damages or prepares its folder -----------------------------------------------------------
def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _tamper_npz(path: Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    key = next(k for k in arrays if k.startswith("a"))
    arrays[key] = arrays[key].copy()
    arrays[key][0] ^= 1  # one bit: a valid zip whose contents no longer match their digest
    np.savez(path, **arrays)


def _tamper_arms(path: Path) -> None:
    data = json.loads(path.read_text())
    data["arms"]["dqn"]["eval_env_steps"] += 1
    path.write_text(json.dumps(data))


def _tamper_sealed_yaml(path: Path) -> None:
    path.write_text(path.read_text().replace("seed: 0", "seed: 1", 1))


def _write(rel: str, content: bytes | str):
    def setup(d: Path):
        p = d / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
    return setup


def _write_sealed(path: Path, body: str) -> None:
    path.write_text(f"{body}# sha256: {hashlib.sha256(body.encode()).hexdigest()}\n")  # sealed, but not YAML


def _unseal_yaml(path: Path) -> None:
    path.write_text(path.read_text().rpartition("# sha256: ")[0])


def _unseal_npz(path: Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "__sha256__"}
    key = next(k for k in arrays if k.startswith("a"))
    arrays[key] = arrays[key].copy()
    arrays[key][0] ^= 1  # edited, and no digest left to tell
    np.savez(path, **arrays)


def _unseal_arms(path: Path) -> None:
    arms = json.loads(path.read_text())["arms"]
    arms["dqn"]["summary"]["eval_return_mean"] = 499.0  # the summary would report it
    path.write_text(json.dumps(arms))


def _truncate_lines(path: Path) -> None:
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[: len(lines) // 2]))  # still valid YAML, half the config


def _only(rel: str, content: str | None = None):
    """A folder D/<rel> holding one config.yaml: the finished run's own (content None) or a hand-written one."""
    def beside(r: Path):
        d = r.parent / rel
        d.mkdir()
        (d / "config.yaml").write_text(content if content is not None else (r / "config.yaml").read_text())
    return beside


SWEEP = "base: {base}\narms: [dqn]\n"


def _sweep(body: str, base: str = QUICK):
    return _write("s.yaml", SWEEP.format(base=base) + body)


def _both(*setups):
    def setup(d: Path):
        for one in setups:
            one(d)
    return setup


# id: (setup(d) or None, argv (D = the scratch folder, R = its copy of the finished run), expected in stderr)
CASES = {
    # a resume never destroys data: a damaged checkpoint is refused before anything is touched
    "resume-npz-truncated": (lambda r: _truncate(r / "checkpoint/rrt.npz"), ["run", "--resume", "R"],
                             "rrt.npz: not a readable npz file"),
    "resume-npz-empty": (lambda r: (r / "checkpoint/rrt.npz").write_bytes(b""), ["run", "--resume", "R"],
                         "rrt.npz: not a readable npz file (0 bytes"),
    "resume-npz-tampered": (lambda r: _tamper_npz(r / "checkpoint/rrt.npz"), ["run", "--resume", "R"],
                            "rrt.npz: contents do not match their sha256"),
    "resume-arms-json-garbage": (lambda r: (r / "checkpoint/arms.json").write_text("{not json"),
                                 ["run", "--resume", "R"], "arms.json: not valid JSON"),
    "resume-arms-json-truncated": (lambda r: _truncate(r / "checkpoint/arms.json"), ["run", "--resume", "R"],
                                   "arms.json: not valid JSON"),
    "resume-arms-json-tampered": (lambda r: _tamper_arms(r / "checkpoint/arms.json"), ["run", "--resume", "R"],
                                  "arms.json: contents do not match their sha256"),
    "resume-arms-json-wrong-shape": (lambda r: (r / "checkpoint/arms.json").write_text("[1, 2]"),
                                     ["run", "--resume", "R"], "arms.json: not a map of finished arms"),
    "resume-ckpt-config-garbage": (lambda r: _write_sealed(r / "checkpoint/config.yaml", "run: [unclosed\n"),
                                   ["run", "--resume", "R"], "checkpoint/config.yaml: not valid YAML"),
    "resume-ckpt-config-tampered": (lambda r: _tamper_sealed_yaml(r / "checkpoint/config.yaml"),
                                    ["run", "--resume", "R"], "config.yaml: contents do not match their sha256"),
    # seals are mandatory: an unsealed file cannot be told from an edited one
    "resume-ckpt-config-unsealed": (lambda r: _unseal_yaml(r / "checkpoint/config.yaml"), ["run", "--resume", "R"],
                                    "checkpoint/config.yaml: no seal line"),
    "resume-ckpt-config-torn": (lambda r: _truncate(r / "checkpoint/config.yaml", 0.6), ["run", "--resume", "R"],
                                "checkpoint/config.yaml: no seal line ('# sha256: ...' at its end), so its contents "
                                "cannot be checked (torn"),
    "resume-npz-unsealed": (lambda r: _unseal_npz(r / "checkpoint/rrt.npz"), ["run", "--resume", "R"],
                            "rrt.npz: no __sha256__ entry"),
    "resume-arms-json-unsealed": (lambda r: _unseal_arms(r / "checkpoint/arms.json"), ["run", "--resume", "R"],
                                  "arms.json: no sha256 seal"),
    "resume-arms-json-empty": (lambda r: (r / "checkpoint/arms.json").write_text("{}"), ["run", "--resume", "R"],
                               "arms.json: no sha256 seal"),
    # a finished arm's buffer is checked against the sha256 its checkpoint entry recorded
    "resume-buffer-missing": (lambda r: (r / "buffers/dqn.npz").unlink(), ["run", "--resume", "R"],
                              "buffers/dqn.npz is missing (the dqn arm finished and wrote it)"),
    "resume-buffer-truncated": (lambda r: _truncate(r / "buffers/dqn.npz"), ["run", "--resume", "R"],
                                "buffers/dqn.npz does not match the sha256"),
    "resume-only-a-config": (_only("only"), ["run", "--resume", "D/only"], "no checkpoint here"),
    "resume-hand-written-config": (_only("hand", "learner: {lr: 0.01}\n"), ["run", "--resume", "D/hand"],
                                   "no checkpoint here"),
    "resume-run-config-truncated": (lambda r: _truncate_lines(r / "config.yaml"), ["run", "--resume", "R"],
                                    "run/config.yaml differs from the checkpoint's sealed copy in"),
    # report: a damaged buffer or summary of a finished run is named
    "report-buffer-truncated": (lambda r: _truncate(r / "buffers/dqn.npz"), ["report", "R"],
                                "buffers/dqn.npz does not match the sha256 its arm recorded"),
    "report-buffer-garbage": (lambda r: (shutil.rmtree(r / "checkpoint"), (r / "buffers/dqn.npz").write_bytes(b"PK junk")),
                              ["report", "R"], "buffers/dqn.npz is not a readable buffer (7 bytes"),
    "report-summary-a-list": (lambda r: (r / "summary.json").write_text("[1, 2, 3]"), ["report", "R"],
                              "summary.json is not a run summary (a list"),
    "resume-run-config-garbage": (lambda r: (r / "config.yaml").write_text("learner: {lr: [\n"),
                                  ["run", "--resume", "R"], "config.yaml is not valid YAML"),
    "resume-not-a-run-folder": (_write("empty/.keep", ""), ["run", "--resume", "D/empty"], "no config.yaml there"),
    "resume-no-such-folder": (None, ["run", "--resume", "D/nowhere"], "no such folder"),
    "resume-with-config": (None, ["run", QUICK, "--resume", "R"], "CONFIG cannot be given with --resume"),
    "resume-with-out": (None, ["run", "--resume", "R", "--out", "D/x"], "--out cannot be given with --resume"),
    "resume-with-overwrite": (None, ["run", "--resume", "R", "--overwrite"], "--overwrite cannot be given"),
    "resume-config-differs": (None, ["run", "--resume", "R", "--set", "learner.lr=0.5"],
                              "the config differs from the interrupted run's in learner.lr"),
    # one run per folder
    "out-empty": (None, ["run", QUICK, "--out", ""], "--out '': give a folder name"),
    "out-unwritable": (None, ["run", QUICK, *TINY, "--out", "/proc/rrt-ray-no-such/run"], "cannot write in '/proc'"),
    "out-holds-a-run": (None, ["run", QUICK, *TINY, "--out", "R"], "already holds a run"),
    "out-is-a-file": (_write("afile", "x"), ["run", QUICK, "--out", "D/afile"], "is a file, not a folder"),
    "out-under-a-file": (_write("afile", "x"), ["run", QUICK, "--out", "D/afile/run"], "is a file, not a folder"),
    # config values
    "lr-inf": (None, ["run", QUICK, "--set", "learner.lr=inf"], "learner.lr='inf': Input should be a finite number"),
    "lr-nan": (None, ["run", QUICK, "--set", "learner.lr=nan"], "learner.lr='nan': Input should be a finite number"),
    "temperature-inf": (None, ["run", QUICK, "--set", "tree.temperature=.inf"],
                        "tree.temperature=inf: Input should be a finite number"),
    "grad-clip-inf": (None, ["run", QUICK, "--set", "learner.grad_clip=inf"], "learner.grad_clip='inf'"),
    "cpus-per-actor-inf": (None, ["run", QUICK, "--set", "explorer.cpus_per_actor=inf"],
                           "explorer.cpus_per_actor='inf'"),
    "state-bound-inf": (None, ["run", QUICK, "--set", "env.state_low=[0, 0, -.inf, 0]",
                               "--set", "env.state_high=[1, 1, 1, 1]"], "env.state_low.2=-inf"),
    "seed-negative": (None, ["run", QUICK, "--set", "run.seed=-5"], "run.seed=-5: Input should be greater than"),
    "arms-twice": (None, ["run", QUICK, "--set", "run.arms=[dqn, dqn]"], "run.arms=['dqn', 'dqn']: each arm at most"),
    "arm-unknown": (None, ["run", QUICK, "--set", "run.arms=[ddqn]"], "run.arms.0='ddqn'"),
    "key-unknown": (None, ["run", QUICK, "--set", "learner.lrr=1"], "learner.lrr: unknown key (allowed:"),
    "section-merge-unknown-key": (None, ["run", QUICK, "--set", "tree={bogus: 1}"], "tree.bogus: unknown key"),
    "section-empty-dict": (None, ["run", QUICK, "--set", "tree={}"], "tree={}: give the keys to set"),
    "set-without-equals": (None, ["run", QUICK, "--set", "learner.lr"], "expected key=value"),
    "guide-off-with-cosine": (None, ["run", QUICK, "--set", "guide.pool_size=0"], "guide.pool_size=0"),
    "learning-starts-too-late": (None, ["run", QUICK, "--set", "baselines.dqn_learning_starts=99999"],
                                 "baselines.dqn_learning_starts=99999"),
    "validation-seeds-overlap": (None, ["run", QUICK, "--set", "eval.validation_seed_base=1000001"],
                                 "eval.validation_seed_base=1000001"),
    "env-unknown": (None, ["run", QUICK, "--set", "env.id=NoSuchEnv-v0"], "NoSuchEnv-v0"),
    # sizes: refused from the config before anything is written or allocated (arms/budget.py)
    "n-samples-too-large": (None, ["run", QUICK, "--set", "tree.n_samples=1000000000000"],
                            "tree.n_samples=1000000000000: the run would need ~"),
    "batch-size-too-large": (None, ["run", QUICK, "--set", "learner.batch_size=1000000000000"],
                             "learner.batch_size=1000000000000: the run would need ~"),
    "dqn-buffer-too-large": (None, ["run", QUICK, "--set", "baselines.dqn_buffer_capacity=1000000000000"],
                             "baselines.dqn_buffer_capacity=1000000000000: the run would need ~"),
    "guide-pool-too-large": (None, ["run", QUICK, "--set", "guide.pool_size=1000000000000"],
                             "guide.pool_size=1000000000000: the run would need ~"),
    "eval-episodes-too-large": (None, ["run", QUICK, "--set", "eval.episodes=1000000000000",
                                       "--set", "eval.validation_seed_base=3000000000000"],
                                "eval.episodes=1000000000000: the run would need ~"),
    "hidden-too-large": (None, ["run", QUICK, "--set", "network.hidden=[100000000000]"],
                         "network.hidden=[100000000000]: the run would need ~"),
    "actors-more-than-cpus": (None, ["run", QUICK, "--set", "explorer.num_actors=8",
                                     "--set", "explorer.cpus_per_actor=100000"],
                              "explorer.num_actors=8: 8 actors x explorer.cpus_per_actor=100000 need 800000 CPUs"),
    # config files
    "config-not-utf8": (_write("latin1.yaml", "run: {name: caf\xe9}\n".encode("latin-1")),
                        ["run", "D/latin1.yaml"], "latin1.yaml is not UTF-8 text (byte 0xe9"),
    "config-duplicate-key": (_write("dup.yaml", "learner:\n  lr: 0.1\n  lr: 0.2\n"), ["run", "D/dup.yaml"],
                             "dup.yaml is not valid YAML (duplicate key 'lr' at line 3"),
    "config-empty": (_write("empty.yaml", ""), ["run", "D/empty.yaml"], "empty.yaml is empty"),
    "config-bad-yaml": (_write("bad.yaml", "learner: {lr: 1\n"), ["run", "D/bad.yaml"], "bad.yaml is not valid YAML"),
    "config-a-list": (_write("list.yaml", "- 1\n- 2\n"), ["run", "D/list.yaml"], "must hold a mapping of sections"),
    "config-not-found": (None, ["run", "D/missing.yaml"], "not found, neither a file nor a shipped config"),
    "config-missing": (None, ["run"], "config: give a YAML config (or --resume DIR)"),
    # sweep files: checked before Ray starts
    "sweep-bad-yaml": (_write("s.yaml", "base: x\narms: [dqn\n"), ["sweep", "D/s.yaml", "--out", "D/sw"],
                       "s.yaml is not valid YAML"),
    "sweep-base-bad-yaml": (lambda r: (_write("b.yaml", "learner: {lr: [\n")(r.parent),
                                       _sweep("", base=str(r.parent / "b.yaml"))(r.parent)),
                            ["sweep", "D/s.yaml", "--out", "D/sw"], "b.yaml is not valid YAML"),
    "sweep-not-utf8": (_write("s.yaml", "base: caf\xe9\n".encode("latin-1")), ["sweep", "D/s.yaml", "--out", "D/sw"],
                       "s.yaml is not UTF-8 text"),
    "sweep-empty": (_write("s.yaml", ""), ["sweep", "D/s.yaml", "--out", "D/sw"], "s.yaml is empty"),
    "sweep-loguniform-one-arg": (_sweep("search: {learner.lr: {loguniform: [1.0e-4]}}\n"),
                                 ["sweep", "D/s.yaml", "--out", "D/sw"], "loguniform needs exactly two arguments"),
    "sweep-loguniform-zero": (_sweep("search: {learner.lr: {loguniform: [0, 1.0e-2]}}\n"),
                              ["sweep", "D/s.yaml", "--out", "D/sw"], "loguniform needs 0 < low < high"),
    "sweep-uniform-string-bound": (_sweep("search: {learner.lr: {uniform: [1e-4, 1.0e-2]}}\n"),
                                   ["sweep", "D/s.yaml", "--out", "D/sw"], "uniform needs two numbers"),
    "sweep-search-bad-value": (_sweep("search: {learner.gamma: {uniform: [0.5, 2.0]}}\n"),
                               ["sweep", "D/s.yaml", "--out", "D/sw"], "search.learner.gamma: learner.gamma=2.0"),
    "sweep-grid-seed": (_sweep("grid: {run.seed: [0, 1]}\n"), ["sweep", "D/s.yaml", "--out", "D/sw"],
                        "grid.run.seed: set per trial from the sweep's seeds"),
    "sweep-grid-arms": (_sweep("grid: {run.arms: [[dqn], [rrt]]}\n"), ["sweep", "D/s.yaml", "--out", "D/sw"],
                        "grid.run.arms: set per trial from the sweep's arms"),
    "sweep-set-seed": (_sweep(""), ["sweep", "D/s.yaml", "--out", "D/sw", "--set", "run.seed=3"],
                       "--set run.seed: set per trial from the sweep's seeds"),
    "sweep-grid-unused-unknown-key": (_sweep("grid: {tree.bogus: [1]}\n"), ["sweep", "D/s.yaml", "--out", "D/sw"],
                                      "grid.tree.bogus: tree.bogus: unknown key"),
    "sweep-grid-and-search": (_sweep("grid: {learner.lr: [0.001]}\nsearch: {learner.lr: {choice: [0.01]}}\n"),
                              ["sweep", "D/s.yaml", "--out", "D/sw"], "learner.lr: both in grid and in search"),
    "sweep-set-and-grid": (_sweep("grid: {learner.lr: [0.001, 0.01]}\n"),
                           ["sweep", "D/s.yaml", "--out", "D/sw", "--set", "learner.lr=0.1"],
                           "--set learner.lr: is also a grid axis"),
    "sweep-arms-twice": (_write("s.yaml", f"base: {QUICK}\narms: [dqn, dqn]\n"),
                         ["sweep", "D/s.yaml", "--out", "D/sw"], "arms=['dqn', 'dqn']: each at most once"),
    "sweep-resume-without-a-sweep": (_sweep(""), ["sweep", "D/s.yaml", "--out", "D/sw", "--resume"],
                                     "sweep --resume: no earlier sweep 's'"),
    "sweep-out-holds-a-sweep": (_both(_sweep(""), _write("sw/s/tuner.pkl", b"")), ["sweep", "D/s.yaml", "--out", "D/sw"],
                                "sweep: '{D}/sw' already holds a sweep 's'"),
    "sweep-grid-too-large": (_sweep("grid: {baselines.dqn_buffer_capacity: [100, 1000000000000]}\n"),
                             ["sweep", "D/s.yaml", "--out", "D/sw"],
                             "baselines.dqn_buffer_capacity=1000000000000: the run would need ~"),
    "sweep-unknown-key": (_sweep("grdi: {}\n"), ["sweep", "D/s.yaml", "--out", "D/sw"], "grdi: unknown sweep key"),
}


SUBPROCESS_CASES = ["resume-npz-tampered", "out-holds-a-run", "lr-inf", "env-unknown", "n-samples-too-large",
                    "config-not-utf8", "sweep-search-bad-value", "sweep-grid-too-large"]
"""one per command path (resume, out, config value, env, size, file, sweep): also through a real `python -m rrt_ray`"""


def _check_case(case, finished_run, tmp_path, call):
    setup, argv, expected = CASES[case]
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    target = tmp_path if setup is None or getattr(setup, "__name__", "") == "setup" else run
    if setup is not None:
        setup(target)
    before = tree_hash(tmp_path)
    argv = [str(run) if a == "R" else a.replace("D/", f"{tmp_path}/") if a.startswith("D/") else a for a in argv]
    code, stderr = call(argv)
    lines = stderr.strip().splitlines()
    assert code == 2, stderr
    assert "Traceback" not in stderr and len(lines) == 1, stderr
    expected = expected.replace("{D}", str(tmp_path))
    assert lines[0].startswith("rrt-ray: error: ") and expected in lines[0], lines[0]
    assert tree_hash(tmp_path) == before  # nothing written, nothing removed: byte for byte as it was


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_exit_2_and_nothing_written(case, finished_run, tmp_path, cli_main):
    def call(argv):
        code, _, stderr = cli_main(*argv, cwd=tmp_path)
        return code, stderr

    _check_case(case, finished_run, tmp_path, call)


@pytest.mark.parametrize("case", SUBPROCESS_CASES)
def test_bad_input_through_a_real_subprocess(case, finished_run, tmp_path):
    def call(argv):
        proc = cli(*argv, cwd=tmp_path)
        return proc.returncode, proc.stderr

    _check_case(case, finished_run, tmp_path, call)


def test_the_table_is_large_enough():
    assert len(CASES) >= 30


def test_section_override_merges_into_the_section(tmp_path, cli_main):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("tree: {temperature: 3.0}\n")
    code, out, err = cli_main("run", cfg, "--set", "tree={rollout_k: 3}", "--print-config", cwd=tmp_path)
    assert code == 0, err
    import yaml

    tree = yaml.safe_load(out)["tree"]
    assert tree["rollout_k"] == 3 and tree["temperature"] == 3.0  # merged, not replaced by the defaults


def test_overwrite_replaces_an_earlier_run(finished_run, tmp_path, cli_main):
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    (run / "notes.txt").write_text("mine")
    code, _, err = cli_main("run", QUICK, *TINY, "--set", "run.arms=[fixed_buffer]", "--set", "run.seed=3", "--out", run,
                            "--overwrite", cwd=tmp_path)
    assert code == 0, err
    summary = json.loads((run / "summary.json").read_text())
    assert list(summary["arms"]) == ["fixed_buffer"] and summary["seed"] == 3
    rows = (run / "evaluations.csv").read_text().strip().splitlines()[1:]
    assert rows and all(r.startswith("fixed_buffer,") for r in rows)  # no rows of the earlier run left
    assert not (run / "buffers" / "dqn.npz").exists() and not (run / "checkpoint" / "rrt.npz").exists()
    assert sorted(p.name for p in (run / "policies").iterdir()) == ["fixed_buffer.npz"]  # none of the earlier run's
    assert (run / "notes.txt").read_text() == "mine"  # only the run's own files are replaced


def test_divergence_stops_the_run_with_one_line_and_the_summary_says_so(tmp_path):
    out = tmp_path / "run"
    proc = cli("run", QUICK, *TINY, "--set", "learner.lr=1e6", "--out", out, cwd=tmp_path, timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("rrt-ray: error:")]
    assert len(errors) == 1 and "rrt: diverged at update" in errors[0] and "learner/q_" in errors[0], proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "diverged" and summary["diverged"][0]["arm"] == "rrt"
    assert summary["arms"] == {} and "arms not run: fixed_buffer, dqn" in summary["notes"][-1]
    assert len((out / "evaluations.csv").read_text().splitlines()) >= 2  # what was evaluated before is kept
    report = cli("report", out, cwd=tmp_path)  # no finished arm to tabulate: says why, in one line
    assert report.returncode == 2 and "1 diverged arm(s), stopped before they finished" in report.stderr


def test_divergence_warn_goes_on_and_records_it(tmp_path, cli_main):
    out = tmp_path / "run"
    code, _, err = cli_main("run", QUICK, *TINY, "--set", "run.arms=[fixed_buffer]", "--set", "learner.lr=1e6",
                            "--set", "learner.on_divergence=warn", "--out", out, cwd=tmp_path)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["diverged"][0]["arm"] == "fixed_buffer:train"
    assert "fixed_buffer" in summary["arms"]


def test_ctrl_c_is_one_line_with_the_resume_command_and_exit_130(tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "rrt_ray", "run", QUICK, *TINY, "--set", "run.arms=[fixed_buffer]",
                             "--set", "learner.updates=100000", "--set", "learner.eval_every=50", "--out", str(out)],
                            cwd=tmp_path, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "evaluations.csv").is_file() or len((out / "evaluations.csv").read_text().splitlines()) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == f"rrt-ray: interrupted; continue with: rrt-ray run --resume {out}"
    again = cli("run", "--resume", out, "--print-config", cwd=tmp_path)  # the command it names is accepted
    assert again.returncode == 0, again.stderr


def test_resume_given_the_checkpoint_folder_resumes_its_run_never_a_nested_one(finished_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    sealed = (run / "checkpoint/config.yaml").read_text()
    proc = cli("run", "--resume", run / "checkpoint", cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert f"resuming its run folder {run}" in proc.stderr
    assert sorted(p.name for p in (run / "checkpoint").iterdir()) == ["arms.json", "buffers", "config.yaml", "policies", "rrt.npz"]
    assert (run / "checkpoint/config.yaml").read_text() == sealed  # still the sealed copy
    assert f"results: {run}\n" in proc.stdout


def test_the_first_line_comes_within_10_s_before_the_heavy_work(tmp_path):
    """Within 10 s of the imports (torch alone takes 3 s on an idle 2-core machine, 12 s at load 8: measured here
    as a baseline, so a loaded machine does not fail the test), and before any evaluation row."""
    import select
    import time

    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "import rrt_ray.arms.run"], cwd=tmp_path, check=True)
    imports = time.monotonic() - t0
    out = tmp_path / "run"
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "rrt_ray", "run", QUICK, *TINY, "--set", "run.arms=[fixed_buffer]",
                             "--out", str(out)], cwd=tmp_path, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True)
    try:
        ready, _, _ = select.select([proc.stderr], [], [], 10.0 + imports)
        assert ready, f"no output within 10 s of the imports ({imports:.1f} s)"
        first = proc.stderr.readline()
        assert time.monotonic() - t0 < 10.0 + imports
        assert first == f"[rrt-ray] run cartpole_quick: arms fixed_buffer, results in {out}\n", first
        assert not (out / "evaluations.csv").exists() or len((out / "evaluations.csv").read_text().splitlines()) <= 1
    finally:
        proc.kill()
        proc.wait(timeout=60)
