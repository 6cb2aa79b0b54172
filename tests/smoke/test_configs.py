"""Shipped configs by name: `rrt-ray configs` lists them, `rrt-ray run NAME` finds them from any folder.

The real files stay in the top-level configs/; `rrt_ray/configs` links there and pyproject's
package-data ships copies in the wheel (checked by hand with a non-editable install; here, that the
globs cover every file).
"""

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

from rrt_ray.config import CONFIGS_DIR, ConfigError, resolve_config, shipped_configs

ROOT = Path(__file__).resolve().parents[2]


def rrt_ray(*args, cwd):
    return subprocess.run([sys.executable, "-m", "rrt_ray", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120)


def test_the_package_configs_are_the_top_level_folder():
    assert CONFIGS_DIR.resolve() == ROOT / "configs"
    files = {p.relative_to(ROOT / "configs").with_suffix("").as_posix() for p in (ROOT / "configs").rglob("*.yaml")}
    assert set(shipped_configs()) == files


def test_package_data_globs_cover_every_config():
    globs = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["rrt_ray"]
    package = ROOT / "rrt_ray"
    shipped = {p for g in globs for p in package.glob(g)}
    assert {package / "configs" / f"{n}.yaml" for n in shipped_configs()} <= shipped


def test_configs_lists_every_shipped_name(tmp_path):
    proc = rrt_ray("configs", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    listed = {line.split()[0] for line in proc.stdout.splitlines()[1:]}
    assert listed == set(shipped_configs())
    assert {"cartpole_quick", "best/cartpole", "sweeps/tiny"} <= listed
    assert "Quick CartPole protocol" in proc.stdout  # each with its file's first comment line


@pytest.mark.parametrize("name, run_name", [("cartpole_quick", "cartpole_quick"), ("best/cartpole", "cartpole_best"),
                                            ("configs/cartpole_quick.yaml", "cartpole_quick")])
def test_run_by_name_from_another_folder(tmp_path, name, run_name, cli_main):
    code, out, err = cli_main("run", name, "--print-config", cwd=tmp_path)  # in process: name resolution is logic
    assert code == 0, err
    assert yaml.safe_load(out)["run"]["name"] == run_name


def test_a_path_that_exists_wins(tmp_path, cli_main):
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "cartpole_quick.yaml").write_text("run:\n  name: mine\n")
    code, out, err = cli_main("run", "configs/cartpole_quick.yaml", "--print-config", cwd=tmp_path)
    assert code == 0, err
    assert yaml.safe_load(out)["run"]["name"] == "mine"


def test_an_unknown_name_is_one_line_and_exit_2(tmp_path):
    proc = rrt_ray("run", "no_such_config", cwd=tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "'no_such_config' not found" in lines[0] and "rrt-ray configs" in lines[0]


def test_sweep_names_look_in_sweeps_and_config_names_do_not():
    assert resolve_config("quick_k", kind="sweep") == CONFIGS_DIR / "sweeps" / "quick_k.yaml"
    assert resolve_config("sweeps/tiny", kind="sweep") == CONFIGS_DIR / "sweeps" / "tiny.yaml"
    with pytest.raises(ConfigError, match="'quick_k' not found"):
        resolve_config("quick_k")


def test_a_shipped_sweep_by_name_resolves_its_base(tmp_path, monkeypatch):
    from rrt_ray.tune.sweep import load_sweep

    monkeypatch.chdir(tmp_path)
    sweep, base, trials = load_sweep("tiny")
    assert Path(base["base_path"]).resolve() == ROOT / "configs" / "cartpole_quick.yaml"
    assert len(trials) == 3
