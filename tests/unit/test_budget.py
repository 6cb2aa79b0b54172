"""arms/budget.py: a run's peak memory from its config, refused (one line) when it cannot fit."""

import os

import pytest

from rrt_ray.arms import budget
from rrt_ray.config import Config, ConfigError, build_config

CARTPOLE = dict(state_dim=4, obs_dim=4, n_actions=2)


def total(cfg: Config) -> float:
    return sum(p.bytes for p in budget.estimate(cfg, **CARTPOLE))


def test_each_sized_field_grows_the_estimate_linearly():
    base = build_config({"tree": {"n_samples": 10**6}})
    bigger = build_config({"tree": {"n_samples": 2 * 10**6}})
    forest = [p.bytes for p in budget.estimate(base, **CARTPOLE) if p.label == "forest"][0]
    # 98 bytes a CartPole node: state 32, obs 16, probs 8, key 12, tried 2, five int32 20, action 2, reward 4, flags 2
    assert forest == (10**6 + 2) * 98
    assert 1.9 < (total(bigger) - total(Config())) / (total(base) - total(Config())) < 2.1
    for section, values in (("learner", {"batch_size": 10**7}), ("guide", {"pool_size": 10**8}),
                            ("eval", {"episodes": 10**7, "validation_seed_base": 10**8}),
                            ("baselines", {"dqn_buffer_capacity": 10**8}), ("network", {"hidden": [10**6]})):
        assert total(build_config({section: values})) > 100 * total(Config()), section


def test_refusal_names_the_largest_field_and_the_estimate():
    cfg = build_config({"guide": {"pool_size": 10**9}})
    with pytest.raises(ConfigError) as err:
        budget.check_memory(cfg, available=2**30)
    msg = str(err.value)
    assert msg.startswith("guide.pool_size=1000000000: the run would need ~") and "(guide pool " in msg
    assert "1.0 GiB available; lower it or pass --allow-large" in msg and "\n" not in msg


def test_allow_large_and_a_run_that_fits_pass():
    cfg = build_config({"guide": {"pool_size": 10**9}})
    assert budget.check_memory(cfg, allow_large=True, available=2**30)
    budget.check_memory(Config(), available=2**30)  # the defaults: a few MiB
    assert budget.available_bytes() > 0


def test_more_actors_than_cpus_is_refused_only_for_a_local_instance(monkeypatch):
    import sys

    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.delitem(sys.modules, "ray", raising=False)  # as in a fresh process: an earlier test's Ray is not ours
    cpus = budget.usable_cpus()
    budget.check_actors(build_config({"explorer": {"num_actors": cpus}}))
    with pytest.raises(ConfigError, match=rf"explorer.num_actors={cpus + 1}: .* the {cpus} this process may use"):
        budget.check_actors(build_config({"explorer": {"num_actors": cpus + 1}}))
    budget.check_actors(build_config({"explorer": {"num_actors": cpus + 1, "cpus_per_actor": 0.5}}))
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:6379")  # an existing cluster decides (RayPool says what it waits for)
    budget.check_actors(build_config({"explorer": {"num_actors": cpus + 1}}))
