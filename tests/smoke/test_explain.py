"""`rrt-ray explain [SECTION[.FIELD]]` through a subprocess: what each config field is, and bad names."""

import subprocess
import sys

from rrt_ray.config import Config


def explain(*args):
    return subprocess.run([sys.executable, "-m", "rrt_ray", "explain", *args], capture_output=True, text=True,
                          timeout=120)


def test_explain_lists_every_section_and_field():
    proc = explain()
    assert proc.returncode == 0, proc.stderr
    for section, field in Config.model_fields.items():
        assert f"\n{section}: " in proc.stdout
        for name in field.annotation.model_fields:
            assert f"\n  {name} " in proc.stdout, (section, name)


def test_explain_one_section_shows_each_field_in_full():
    proc = explain("tree")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("tree: ")
    assert "tree.rollout_k\n  type:    int\n  default: 5\n  allowed: >= 1\n" in proc.stdout
    assert "learner." not in proc.stdout


def test_explain_one_field():
    proc = explain("tree.metric")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[:3] == ["tree.metric", "  type:    str", "  default: cosine_softmax_q"]
    assert lines[3] == "  allowed: one of cosine_softmax_q, euclidean_state"
    assert "nearest-node similarity" in proc.stdout


def test_explain_markdown_is_one_table_per_section():
    proc = explain("--markdown")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("| field | type | default | allowed | what |") == len(Config.model_fields)


def test_unknown_names_are_one_line_and_exit_2():
    for target, says in [("tree.foo", "unknown field of tree (allowed: n_samples, rollout_k,"),
                         ("trees", "unknown section 'trees' (allowed: run, env,"),
                         ("tree.rollout_k.x", "unknown field of tree")]:
        proc = explain(target)
        assert proc.returncode == 2, target
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"rrt-ray: error: explain {target!r}: ") and says in lines[0]
        assert proc.stdout == ""


def test_help_mentions_explain():
    proc = subprocess.run([sys.executable, "-m", "rrt_ray", "--help"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "explain" in proc.stdout
