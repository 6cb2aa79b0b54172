"""Where learner.restarts' later learners train (arms.tasks.learners_on_ray), the room their Ray tasks get in
a Tune trial's placement group and in the memory estimate, and the divergence a task hands back. No Ray."""

from __future__ import annotations

import pickle
import sys

import pytest

from rrt_ray.arms import budget
from rrt_ray.distributed import tasks
from rrt_ray.config import build_config
from rrt_ray.errors import DivergenceError

TWO = {"run": {"arms": ["rrt"]}, "learner": {"restarts": 2}}


@pytest.fixture
def fresh_process(monkeypatch):
    """As a run's process before Ray starts: no RAY_ADDRESS, no Ray up (an earlier test's Ray is not ours)."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.delitem(sys.modules, "ray", raising=False)
    return monkeypatch


def test_later_learners_go_to_ray_tasks_only_where_there_are_cpus_for_them(fresh_process):
    fresh_process.setattr(tasks, "usable_cpus", lambda: 2)
    assert tasks.learners_on_ray(build_config({}, {"run.arms": ["rrt"], "learner.restarts": 2}))
    for off in ({"learner.restarts": 1}, {"learner.parallel_restarts": False}, {"run.arms": ["dqn"]}):
        assert not tasks.learners_on_ray(build_config({}, {"run.arms": ["rrt"], "learner.restarts": 2, **off}))
    fresh_process.setattr(tasks, "usable_cpus", lambda: 1)  # one core: no gain, no Ray started for it
    assert not tasks.learners_on_ray(build_config({}, {"run.arms": ["rrt"], "learner.restarts": 2}))
    fresh_process.setenv("RAY_ADDRESS", "127.0.0.1:6379")  # a cluster has its own CPUs
    assert tasks.learners_on_ray(build_config({}, {"run.arms": ["rrt"], "learner.restarts": 2}))


def test_a_trials_placement_group_holds_a_bundle_per_later_learner(fresh_process):
    pytest.importorskip("ray.tune")
    from rrt_ray.tune import tuner

    fresh_process.setattr(tasks, "usable_cpus", lambda: 2)
    sweep, trial = {"base": {}, "fixed": {}}, {"arm": "rrt", "seed": 0}
    for restarts, bundles in ((1, [{"CPU": 1}]), (3, [{"CPU": 1}] * 3)):
        params = {"trial": trial, "_sweep": sweep, "learner.restarts": restarts}
        assert tuner.trial_resources(params).bundles == bundles
    params = {"trial": trial, "_sweep": sweep, "learner.restarts": 2, "explorer.num_actors": 2}
    assert tuner.trial_resources(params).bundles == [{"CPU": 1}, {"CPU": 1.0}, {"CPU": 1.0}, {"CPU": 1}]


def test_the_memory_estimate_counts_each_later_learners_pool(fresh_process):
    fresh_process.setattr(tasks, "usable_cpus", lambda: 2)
    parts = lambda over: {p.label: p.bytes for p in budget.estimate(build_config({}, over), state_dim=2, obs_dim=2,
                                                                     n_actions=3)}
    one = parts({"run.arms": ["rrt"], "learner.restarts": 3, "learner.parallel_restarts": False})
    three = parts({"run.arms": ["rrt"], "learner.restarts": 3})
    assert "later learners' pools" not in one
    assert three["later learners' pools"] == 2 * three["rrt pool"] / 2  # two copies of the forest's transitions


def test_a_divergence_survives_the_trip_back_from_a_ray_task():
    err = DivergenceError(update=7, quantity="learner/q_max", value=float("inf"), limit=None, arm="rrt:fresh.2")
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is DivergenceError and str(back) == str(err) and back.as_dict() == err.as_dict()
