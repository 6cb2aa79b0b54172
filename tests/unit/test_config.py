"""Strict, typed configs and the CLI's one-line errors (exit code 2, nothing written)."""

import subprocess
import sys

import pytest
import yaml

from rrt_ray.config import ConfigError, build_config, load_config


def test_casts_declared_types():
    cfg = build_config({"learner": {"lr": "3e-4", "updates": "10"}}, {"tree.rollout_k": "7"})
    assert cfg.learner.lr == pytest.approx(3e-4) and cfg.learner.updates == 10 and cfg.tree.rollout_k == 7


@pytest.mark.parametrize("data, message", [
    ({"tree": {"rollout_k": 0}}, r"tree.rollout_k=0: Input should be greater than or equal to 1"),
    ({"tree": {"n_samples": 0}}, r"tree.n_samples=0: Input should be greater than or equal to 1"),
    ({"tree": {"temperature": 0}}, r"tree.temperature=0: Input should be greater than 0"),
    ({"tree": {"metric": "manhattan"}}, r"tree.metric='manhattan': Input should be 'cosine_softmax_q' or 'euclidean_state'"),
    ({"tree": {"target": "gaussian"}}, r"tree.target='gaussian': Input should be 'uniform_state'"),
    ({"tree": {"rolout_k": 5}}, r"tree.rolout_k: unknown key \(allowed: .*rollout_k"),
    ({"learner": {"updates": "many"}}, r"learner.updates='many': Input should be a valid integer"),
    ({"env": {"id": "Nope-v0"}}, r"env.id='Nope-v0': unknown env"),
    ({"env": {"id": "MountainCar-v0", "state_low": [0.0], "state_high": [1.0]}}, r"env.state_low=\[0.0\]: needs 2 values"),
    ({"tree": {"inert_try_rate": 0.5}}, r"tree.inert_try_rate=0.5: skips the untried actions that tree.expand='all'"),
    ({"tree": {"inert_try_rate": 1.5}}, r"tree.inert_try_rate=1.5: Input should be less than or equal to 1"),
])
def test_bad_values_name_field_value_and_allowed(data, message):
    with pytest.raises(ConfigError, match=message) as err:
        build_config(data)
    assert "\n" not in str(err.value)


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "rrt_ray", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.parametrize("override", ["tree.rollout_k=0", "tree.metric=l1", "nosuch.key=1", "tree.temperature=-1",
                                      "env.id=Nope-v0"])
def test_cli_config_error_exit_2_nothing_written(tmp_path, override):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"run:\n  out_dir: {tmp_path / 'out'}\n")
    proc = run_cli("run", str(cfg), "--set", override, cwd=tmp_path)
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("rrt-ray: error: ")
    assert not (tmp_path / "out").exists()


def test_yaml_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n")
    with pytest.raises(ConfigError, match="must hold a mapping"):
        load_config(bad)


@pytest.mark.parametrize("data, message", [
    ({"guide": {"pool_size": 0}}, "guide.pool_size=0: a forest without a guide needs tree.metric='euclidean_state'"),
    ({"learner": {"target": "graph"}, "run": {"mode": "online"}},
     "learner.target='graph': in run.mode='online' the newest transitions have no graph value yet"),
    ({"learner": {"restarts": 2, "target": "td"}, "run": {"mode": "online"}},
     "learner.restarts=2: more learners on one fixed forest is run.mode='paper' only"),
])
def test_learning_option_cross_checks(data, message):
    from rrt_ray.config import build_config

    with pytest.raises(ConfigError) as err:
        build_config(data)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_graph_targets_refuse_a_stochastic_env(monkeypatch):
    from rrt_ray.config import build_config
    from rrt_ray.envs import registry

    spec = registry.get_spec("CartPole-v1")
    monkeypatch.setitem(registry._REGISTRY, "CartPole-v1", registry.EnvSpec(
        spec.id, spec.factory, spec.state_dim, spec.solved_threshold, spec.goal_on_termination, deterministic=False))
    with pytest.raises(ConfigError, match="graph targets need a deterministic env"):
        build_config({"learner": {"target": "graph"}})


def test_one_budget_sets_every_arms_env_steps_and_derives_the_sizes_that_scale():
    from rrt_ray.config import build_config

    cfg = build_config({"run": {"env_steps": 20000}, "guide": {"pool_size": 0}, "tree": {"metric": "euclidean_state"}})
    assert (cfg.tree.n_samples, cfg.baselines.dqn_env_steps, cfg.baselines.fixed_buffer_size) == (20000,) * 3
    assert (cfg.learner.updates, cfg.learner.eval_every) == (2500, 125)
    assert build_config({"run": {"env_steps": 20000}}).tree.n_samples == 15000  # after the guide's pool
    kept = build_config({"run": {"env_steps": 20000}, "learner": {"updates": 300}})
    assert (kept.learner.updates, kept.learner.eval_every) == (300, 15)
    again = build_config(cfg.to_dict())  # a saved config reloads to itself
    assert again == cfg
    with pytest.raises(ConfigError, match=r"tree.n_samples=5: conflicts with run.env_steps=20000"):
        build_config({"run": {"env_steps": 20000}, "tree": {"n_samples": 5}})
    with pytest.raises(ConfigError, match=r"run.env_steps=100: must exceed guide.pool_size=5000"):
        build_config({"run": {"env_steps": 100}})
    online = {"run": {"env_steps": 20000, "mode": "online"}, "explorer": {"warmup_steps": 500}}
    assert build_config(online).tree.n_samples == 19500  # online: after the warm-up's random walk, no guide pool
    with pytest.raises(ConfigError, match=r"run.env_steps=100: must exceed explorer.warmup_steps=500"):
        build_config({**online, "run": {"env_steps": 100, "mode": "online"}})


def test_the_budget_spreads_the_roots_only_where_each_reset_draws_its_own_layout():
    """MiniGrid (EnvSpec.layouts): one root per ROOT_STEPS tree steps, at least one; a fixed-layout env keeps one;
    a config that sets tree.n_roots keeps its own; the saved config (roots written out) reloads to itself."""
    pytest.importorskip("minigrid")
    from rrt_ray.config import ROOT_STEPS, build_config

    grid = {"run": {"env_steps": 100000}, "guide": {"pool_size": 0}, "tree": {"metric": "euclidean_state"},
            "env": {"id": "MiniGrid-DoorKey-8x8-v0"}}
    cfg = build_config(grid)
    assert cfg.tree.n_roots == 100000 // ROOT_STEPS == 16
    assert build_config(cfg.to_dict()) == cfg
    assert build_config({**grid, "run": {"env_steps": 3000}}).tree.n_roots == 1
    assert build_config({**grid, "tree": {"metric": "euclidean_state", "n_roots": 3}}).tree.n_roots == 3
    assert build_config({**grid, "env": {"id": "SparseKeyDoor-v0"}}).tree.n_roots == 1
    assert build_config({**grid, "env": {"id": "Acrobot-v1"}}).tree.n_roots == 1
    assert build_config({"env": {"id": "MiniGrid-DoorKey-8x8-v0"}}).tree.n_roots == 1  # no budget, nothing derived


def test_the_grid_overlay_applies_only_to_a_grid_observation_and_a_set_key_wins(tmp_path):
    """run.on_grid_observation: its keys replace the sections' on a MiniGrid id, nowhere else; a --set of one of its
    keys (dotted or as a section) keeps the user's value; the resolved config holds the outcome and an empty
    overlay, so it reloads to itself (a resume cannot apply the overlay over a --set); a typo in the overlay is
    refused on every env, naming the overlay's key; --print-config says what was applied."""
    pytest.importorskip("minigrid")
    from rrt_ray.config import build_config

    base = {"learner": {"target": "td_graph_bound"}, "network": {"input_norm": "obs_bounds"},
            "run": {"on_grid_observation": {"network": {"input_features": "egocentric", "input_norm": "none"},
                                            "learner": {"target": "graph", "margin_weight": 1.0}}}}
    plain = build_config(base)  # CartPole: nothing applied, the overlay kept
    assert (plain.network.input_features, plain.learner.target) == ("none", "td_graph_bound")
    assert plain.run.on_grid_observation == base["run"]["on_grid_observation"] and build_config(plain.to_dict()) == plain
    grid = build_config(base, {"env.id": "MiniGrid-FourRooms-v0"})
    assert (grid.network.input_features, grid.network.input_norm) == ("egocentric", "none")
    assert (grid.learner.target, grid.learner.margin_weight) == ("graph", 1.0)
    assert grid.run.on_grid_observation == {} and grid._grid_overlay["learner.target"] == "graph"
    assert build_config(grid.to_dict()) == grid
    mine = build_config(base, {"env.id": "MiniGrid-FourRooms-v0", "learner.target": "td_graph_bound"})
    assert (mine.learner.target, mine.learner.margin_weight) == ("td_graph_bound", 1.0)
    assert build_config(mine.to_dict()).learner.target == "td_graph_bound"  # the resume keeps the user's value
    section = build_config(base, {"env.id": "MiniGrid-FourRooms-v0", "network": {"input_features": "none"}})
    assert (section.network.input_features, section.network.input_norm) == ("none", "none")
    bad = {**base, "run": {"on_grid_observation": {"learner": {"targte": "graph"}}}}
    with pytest.raises(ConfigError, match=r"^run.on_grid_observation.learner.targte: unknown key \(allowed: "):
        build_config(bad)
    with pytest.raises(ConfigError, match=r"^run.on_grid_observation=\['learner'\]: must map sections to keys"):
        build_config({"run": {"on_grid_observation": ["learner"]}})
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump(base))
    proc = run_cli("run", str(cfg), "--set", "env.id=MiniGrid-FourRooms-v0", "--print-config", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    line = next(l for l in proc.stdout.splitlines() if l.startswith("# applied for a grid observation"))
    assert "network.input_features=egocentric" in line and "learner.target=graph" in line


def test_a_retired_field_loads_at_the_value_that_left_it_alone_and_is_refused_at_any_other(tmp_path):
    """A config.yaml saved before eval.forest_resolution was retired (a run folder to resume) still loads where it
    holds null; 0.1 changed what the old version did, so it is refused by name."""
    import yaml

    from rrt_ray.config import Config

    saved = Config().to_dict()
    saved["eval"]["forest_resolution"] = None
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(saved))
    assert load_config(path) == Config()
    saved["eval"]["forest_resolution"] = 0.1
    path.write_text(yaml.safe_dump(saved))
    with pytest.raises(ConfigError, match=r"^eval\.forest_resolution: unknown key"):
        load_config(path)


def test_a_resumed_run_config_from_before_tree_inert_actions_keeps_the_rule_it_ran_with(tmp_path):
    """A config.yaml saved before tree.inert_actions existed ran the learnt rule: a resume (saved_run) keeps it;
    the same file as a new config gets today's default, and a saved value is kept as it is."""
    from rrt_ray.config import Config

    data = Config(tree={"expand": "all", "inert_try_rate": 0.125}).to_dict()
    del data["tree"]["inert_actions"]
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_config(path, saved_run=True).tree.inert_actions == "learnt"
    assert load_config(path).tree.inert_actions == "declared"
    data["tree"]["inert_actions"] = "declared"
    path.write_text(yaml.safe_dump(data))
    assert load_config(path, saved_run=True).tree.inert_actions == "declared"
