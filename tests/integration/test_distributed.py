"""Distributed RRT-RL on a real local Ray (2 CPUs): actors, weight sync, both modes, faults, resume."""

from __future__ import annotations

import numpy as np
import pytest

from rrt_ray.arms.run import run
from rrt_ray.buffer import UniformReplay
from rrt_ray.config import build_config
from rrt_ray.distributed import ray_pool
from rrt_ray.distributed.pool import make_pool
from rrt_ray.learner import NumpyQ
from rrt_ray.tree import guidance
from tests.conftest import random_weights

pytestmark = pytest.mark.ray

SMALL_NET = {"network.hidden": [64, 64], "eval.episodes": 10, "run.progress": False, "learner.gamma": 0.99}
# a quick online run that learns on CartPole (see configs/cartpole_online.yaml for the full one)
ONLINE = {**SMALL_NET, "run.arms": ["rrt"], "run.mode": "online", "learner.batch_size": 128,
          "learner.updates": 1200, "learner.eval_every": 400, "learner.target_update_every": 100,
          "tree.n_samples": 1100, "tree.metric": "euclidean_state", "tree.temperature": 20.0,
          "explorer.warmup_steps": 300, "explorer.grow_chunk": 50, "explorer.sync_every": 50,
          "explorer.updates_per_sample": 1.0, "explorer.num_actors": 2}


def forest_transitions(state: dict) -> np.ndarray:
    """(obs, action, next_obs) rows of every edge of a checkpointed forest."""
    f = state["forest"]
    child = np.flatnonzero(f["parent"] >= 0)
    return np.concatenate([f["obs"][f["parent"][child]], f["action"][child, None], f["obs"][child]], axis=1)


def rows_of(t) -> np.ndarray:
    return np.concatenate([t.obs, t.action[:, None], t.next_obs], axis=1)


def sort_rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


def test_two_actors_grow_disjoint_forests_merged_exactly_once(ray_local):
    cfg = build_config({}, {"explorer.num_actors": 2, "tree.temperature": 5.0})
    pool = make_pool("rrt", cfg, np.random.SeedSequence(0).spawn(2), weights=random_weights(4, 2), version=0)
    try:
        assert len({w["pid"] for w in pool.where()}) == 2  # two processes
        for i in pool.live:  # two chunks queued per actor; taken as they arrive
            pool.submit(i, 150)
            pool.submit(i, 150)
        buffer = UniformReplay(600, 4)
        while pool.pending():
            for _, t in pool.collect():
                buffer.add(t)
        assert len(buffer) == buffer.added == 600
        states = pool.call("get_state")
        roots = [s["forest"]["state"][0] for s in states]
        assert not np.allclose(roots[0], roots[1])  # different root states, from different seeds
        assert states[0]["reset_seeds"] != states[1]["reset_seeds"]
        edges = [forest_transitions(s) for s in states]
        assert [len(e) for e in edges] == [300, 300]
        assert not set(map(tuple, edges[0])) & set(map(tuple, edges[1]))  # disjoint
        # the buffer holds exactly the union of both forests: each transition once
        np.testing.assert_array_equal(sort_rows(rows_of(buffer.contents())), sort_rows(np.concatenate(edges)))
    finally:
        pool.close()


def test_weights_versions_rise_and_forests_reembed(ray_local):
    cfg = build_config({}, {"explorer.num_actors": 2, "tree.temperature": 2.0})
    pool = make_pool("rrt", cfg, np.random.SeedSequence(1).spawn(2), weights=random_weights(4, 2), version=0)
    try:
        versions = []
        for v, seed in [(0, None), (7, 1), (9, 2)]:
            if seed is not None:
                weights = random_weights(4, 2, seed=seed)
                pool.set_weights(v, weights)  # one ray.put, the same ref to both actors
            versions.append(np.unique(pool.grow(200).weights_version).tolist())
        assert versions == [[0], [7], [9]]
        assert [s["tree/reembeds"] for s in pool.stats()] == [2.0, 2.0]
        q = NumpyQ(weights)
        for s in pool.call("get_state"):  # every node's softmax-Q is the newest Q's
            f = s["forest"]
            np.testing.assert_allclose(f["probs"], guidance.softmax(q(f["obs"]), 2.0), rtol=1e-5, atol=1e-6)
    finally:
        pool.close()


def test_paper_mode_distributed_learns(ray_local, tmp_path):
    cfg = build_config({}, {**SMALL_NET, "run.arms": ["rrt"], "explorer.num_actors": 2, "learner.batch_size": 128,
                            "learner.updates": 1500, "learner.eval_every": 300, "guide.pool_size": 2000,
                            "learner.target_update_every": 100, "tree.n_samples": 1000, "tree.temperature": 20.0})
    _, summary = run(cfg, tmp_path / "run")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps_by_phase"] == {"guide_pool": 2000, "tree": 1000}  # N split exactly over 2 actors
    assert arm["tree"]["tree/transitions"] == 1000 and arm["tree"]["tree/roots"] == 2
    assert arm["selected_eval_mean"] > 60, arm  # a random policy scores ~22
    assert summary["explorer/restarts"] == 0


def test_online_mode_distributed_learns(ray_local, tmp_path):
    _, summary = run(build_config({}, ONLINE), tmp_path / "run")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 1400 and arm["env_steps_by_phase"] == {"warmup": 300, "tree": 1100}
    assert arm["tree"]["tree/transitions"] == 1100 and arm["tree"]["tree/reembeds"] > 10
    assert arm["explorer"]["explorer/weights_lag_max"] > 0  # actors grow while the learner trains
    assert arm["selected_eval_mean"] > 60, arm


def test_killed_actor_is_restarted_and_the_run_completes(ray_local, tmp_path, monkeypatch, capfd):
    pools = []
    init = ray_pool.RayPool.__init__

    def track(self, *a, **kw):
        init(self, *a, **kw)
        pools.append(self)

    monkeypatch.setattr(ray_pool.RayPool, "__init__", track)

    def kill_one(row):
        if row["updates"] == 400:  # mid-run, with a grow in flight on each actor
            ray_local.kill(pools[-1].slots[0].handle, no_restart=False)

    cfg = build_config({}, {**ONLINE, "learner.updates": 800})
    run_dir, summary = run(cfg, tmp_path / "run", on_row=kill_one)
    err = capfd.readouterr().err
    assert "explorer 0 (rrt) died" in err and "re-seeded and re-synced" in err, err[-3000:]
    assert summary["explorer/restarts"] >= 1 and summary["arms"]["rrt"]["explorer"]["explorer/restarts"] >= 1
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 1400 and arm["tree"]["tree/transitions"] == 1100  # nothing lost, nothing twice
    with np.load(run_dir / "buffers" / "rrt.npz") as z:
        assert len(z["action"]) == 1400


def _resumed_at(err: str) -> int:
    """The update a resumed online loop continued from (0 when it did not resume one)."""
    import re

    found = re.search(r"resuming the online loop from its checkpoint at update (\d+)", err)
    return int(found.group(1)) if found else 0


class Interrupt(Exception):
    pass


INTERRUPTED = {**ONLINE, "learner.updates": 800, "learner.eval_every": 200}


@pytest.fixture(scope="module")
def interrupted_run(ray_module, tmp_path_factory):
    """The online run below, stopped at update 600: after the loop's first checkpoint (update 400): the warm-up's
    300 updates hold the evaluation at 200, and an interrupt there would leave no loop state, so the "resume"
    would quietly start over. Run once; each test resumes its own copy (a run folder may be moved)."""

    def stop(row):
        if row["updates"] == 600:
            raise Interrupt

    template = tmp_path_factory.mktemp("interrupted") / "run"
    with pytest.raises(Interrupt):
        run(build_config({}, INTERRUPTED), template, on_row=stop)
    assert (template / "checkpoint" / "rrt.npz").exists()
    return template


def copy_of(template, tmp_path):
    import shutil

    return shutil.copytree(template, tmp_path / "run")


def test_resume_distributed_keeps_the_totals(ray_local, interrupted_run, tmp_path, capfd):
    run_dir = copy_of(interrupted_run, tmp_path)
    capfd.readouterr()
    _, summary = run(build_config({}, INTERRUPTED), None, resume=run_dir)
    assert _resumed_at(capfd.readouterr().err) >= 400
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 1400 and arm["updates"] == 800 and arm["tree"]["tree/transitions"] == 1100
    with np.load(run_dir / "buffers" / "rrt.npz") as z:
        assert len(z["action"]) == 1400


@pytest.mark.parametrize("when", ["during", "after"])
def test_actor_killed_while_it_restores_its_state(ray_local, interrupted_run, tmp_path, monkeypatch, capfd, when):
    """Resume: explorer 0 dies as it is handed its checkpointed forest, or just after (before its next grow
    returns). Its new life is rebuilt, and the run ends with the same totals, the death counted."""
    run_dir = copy_of(interrupted_run, tmp_path)
    restore = ray_pool.RayPool.restore
    killed = []

    def kill_and_restore(self, states, restarts=()):
        if when == "after":
            restore(self, states, restarts)
        killed.append(True)
        ray_local.kill(self.slots[0].handle, no_restart=False)  # Ray restarts it
        if when == "during":
            restore(self, states, restarts)

    monkeypatch.setattr(ray_pool.RayPool, "restore", kill_and_restore)
    capfd.readouterr()
    _, summary = run(build_config({}, INTERRUPTED), None, resume=run_dir)
    err = capfd.readouterr().err
    assert _resumed_at(err) >= 400, err[-3000:]
    assert killed and "explorer 0 (rrt) died" in err, err[-3000:]
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 1400 and arm["updates"] == 800 and arm["tree"]["tree/transitions"] == 1100
    assert arm["explorer"]["explorer/restarts"] >= 1 and summary["explorer/restarts"] >= 1
    with np.load(run_dir / "buffers" / "rrt.npz") as z:
        assert len(z["action"]) == 1400


def test_actors_ray_cannot_place_get_a_wait_message_naming_the_resources(ray_local, capsys):
    """On an existing cluster short of CPUs Ray waits for the actors silently: the pool says what it waits for."""
    ray = ray_local

    @ray.remote
    class Probe:
        def ping(self):
            return 1

    small = Probe.options(num_cpus=0.5).remote()
    ray_pool._wait_placed([small.ping.remote()], 0.5, after_s=30.0)
    assert "waiting for Ray" not in capsys.readouterr().err  # placed: nothing to say
    big = Probe.options(num_cpus=1000).remote()
    try:
        ray_pool._wait_placed([big.ping.remote()], 1000, after_s=1.0)
        err = capsys.readouterr().err
        assert "[rrt-ray] waiting for Ray to start 1 of 1 explorer actor(s), each needs {'CPU': 1000} " \
               "(explorer.cpus_per_actor); the cluster has" in err and "CPUs free" in err, err
    finally:
        ray.kill(big)
        ray.kill(small)
