"""The demo's one table: its first line names the winner on the selected snapshot's test mean."""

import pytest

from rrt_ray.arms.demo import DemoFile, headline, load_demo, table
from rrt_ray.config import ConfigError


def row(label, selected, final=100.0):
    return {"label": label, "config": "c", "selected": selected, "selected_std": 1.0, "final": final,
            "final_std": 2.0, "env_steps": 5000, "wall_s": 12.3, "run_dir": "/tmp/x/c"}


def test_headline_names_the_winner_and_the_runner_up():
    rows = [row("dqn", 257.3), row("rrt (best recipe)", 500.0), row("rrt (quick)", 120.0)]
    assert headline(rows, 5000) == "rrt (best recipe) won: 500.0 vs dqn 257.3 at 5,000 env steps"


def test_headline_says_tie():
    assert headline([row("a", 500.0), row("b", 500.0), row("c", 1.0)], 5000) == "tie: a and b at 500.0 each, at 5,000 env steps"


def test_a_three_way_tie_names_all_three():
    assert headline([row("a", 9.3), row("b", 9.3), row("c", 9.3)], 300) == "tie: a, b and c at 9.3 each, at 300 env steps"


def test_without_a_selected_snapshot_the_final_one_counts():
    assert headline([row("a", None, final=30.0), row("b", 20.0)], 300).startswith("a won: 30.0 vs b 20.0")


def test_table_is_one_row_per_entry_in_order():
    demo = DemoFile(env_steps=5000, entries=[{"label": "x", "config": "c", "arm": "rrt"},
                                             {"label": "y", "config": "c", "arm": "dqn"}])
    text = table([row("x", 1.0), row("y", None)], demo, env_id="CartPole-v1")
    lines = text.splitlines()
    assert lines[0] == "y won: 100.0 vs x 1.0 at 5,000 env steps"  # y has no selected snapshot: its final counts
    assert "| x | c | 1.0 ± 1.0 | 100.0 ± 2.0 | 5,000 | 12 |" in lines
    assert "| y | c | — | 100.0 ± 2.0 | 5,000 | 12 |" in lines


def test_labels_must_be_distinct(tmp_path):
    path = tmp_path / "d.yaml"
    path.write_text("env_steps: 10\nentries:\n  - {label: a, config: c, arm: rrt}\n  - {label: a, config: c, arm: dqn}\n")
    with pytest.raises(ConfigError, match="each label at most once"):
        load_demo(path)
