"""The field reference behind `rrt-ray explain`: read from the pydantic models, so it says what a config accepts."""

import re
from pathlib import Path

import pytest

from rrt_ray.config import Config, ConfigError
from rrt_ray.report import explain

ROOT = Path(__file__).resolve().parents[2]


def every_field():
    return [(s, n) for s, f in Config.model_fields.items() for n in f.annotation.model_fields]


@pytest.mark.parametrize("section, name", every_field())
def test_every_field_has_a_doc_string(section, name):
    assert explain.describe(section, name).doc, f"{section}.{name}: write a doc string under the field"


def test_every_section_has_a_doc_string():
    assert all(model.__doc__ for model in explain.sections().values())


@pytest.mark.parametrize("target, type_, default, allowed", [
    ("tree.rollout_k", "int", "5", ">= 1"),
    ("learner.gamma", "float", "0.999", ">= 0; <= 1"),
    ("learner.lr", "float", "0.001", "> 0"),
    ("learner.grad_clip", "float or null", "null", "> 0"),
    ("learner.double_q", "bool", "false", ""),
    ("network.hidden", "list of int", "[256, 256]", "at least 1 item"),
    ("run.mode", "str", "paper", "one of paper, online"),
    ("run.arms", "list of str", "[rrt, fixed_buffer, dqn]",
     "each one of rrt, fixed_buffer, dqn, rllib_dqn, rllib_rrt, sb3_dqn; at least 1 item"),
])
def test_type_default_and_bounds_come_from_the_model(target, type_, default, allowed):
    doc = explain.describe(*target.split("."))
    assert (doc.name, doc.type, doc.default, doc.allowed) == (target, type_, default, allowed)


def test_doc_is_the_string_under_the_field_as_one_paragraph():
    doc = explain.describe("tree", "rollout_k").doc
    assert doc == "K: steps per rollout from the nearest node"
    assert "\n" not in explain.describe("run", "env_steps").doc


def test_resolve_names_what_is_allowed():
    assert explain.resolve(None) == (None, None)
    assert explain.resolve("tree") == ("tree", None)
    assert explain.resolve("tree.rollout_k") == ("tree", "rollout_k")
    with pytest.raises(ConfigError, match=r"explain 'tre': unknown section 'tre' \(allowed: run, env, network"):
        explain.resolve("tre")
    with pytest.raises(ConfigError, match=r"explain 'eval.foo': unknown field of eval \(allowed: episodes, "):
        explain.resolve("eval.foo")


def test_docs_configuration_holds_the_current_reference():
    """docs/configuration.md carries `rrt-ray explain --markdown` between its markers; regenerate it when a
    field changes: python -m rrt_ray explain --markdown, pasted between the two marker lines."""
    page = (ROOT / "docs" / "configuration.md").read_text()
    found = re.search(re.escape(explain.BEGIN) + r"\n(.*?)" + re.escape(explain.END), page, re.S)
    assert found, "docs/configuration.md lost its generated-reference markers"
    assert found.group(1).strip() == explain.markdown().strip(), (
        "docs/configuration.md's field reference is out of date: `make docs-config` regenerates it")


def test_write_reference_replaces_only_the_marked_block(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(f"# intro\n\n{explain.BEGIN}\nSTALE REFERENCE\n{explain.END}\n\nafter\n")
    explain.write_reference(page)
    text = page.read_text()
    assert text.startswith("# intro\n\n") and text.endswith(f"{explain.END}\n\nafter\n") and "STALE REFERENCE" not in text
    assert explain.markdown().strip() in text
