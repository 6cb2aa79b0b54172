"""A two-node Ray cluster on this machine (ray.cluster_utils.Cluster): actors on both nodes, a run completes."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from rrt_ray.arms.run import run
from rrt_ray.config import build_config
from rrt_ray.distributed.pool import make_pool
from tests.conftest import random_weights
from tests.integration.test_distributed import ONLINE

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def two_nodes():
    import ray
    from ray.cluster_utils import Cluster

    if os.environ.get("RAY_ADDRESS"):
        pytest.skip("attached to an external cluster (RAY_ADDRESS)")
    if ray.is_initialized():
        ray.shutdown()  # the session's 2-CPU Ray; the next test that needs it starts it again
    tmp = tempfile.mkdtemp(prefix="rrt-cl-", dir="/tmp")
    with pytest.MonkeyPatch.context() as mp:
        # Cluster writes its address file to $RAY_TMPDIR/ray: keep it (and every session dir) private
        mp.setenv("RAY_TMPDIR", tmp)
        os.makedirs(os.path.join(tmp, "ray"))
        cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "temp_dir": os.path.join(tmp, "ray")})
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        ray.init(address=cluster.address)
        try:
            yield ray, cluster.address
        finally:
            ray.shutdown()
            cluster.shutdown()
            shutil.rmtree(tmp, ignore_errors=True)


def test_actors_land_on_both_nodes_and_an_online_run_completes(two_nodes, tmp_path):
    ray, address = two_nodes
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    cfg = build_config({}, {"explorer.num_actors": 2})
    pool = make_pool("rrt", cfg, np.random.SeedSequence(0).spawn(2), weights=random_weights(4, 2), version=0)
    try:
        assert len({w["node_id"] for w in pool.where()}) == 2  # one actor per node (1 CPU each)
        assert len(pool.grow(200)) == 200
    finally:
        pool.close()
    _, summary = run(build_config({}, {**ONLINE, "learner.updates": 200, "learner.eval_every": 200}), tmp_path / "run")
    arm = summary["arms"]["rrt"]
    assert arm["env_steps"] == 1400 and arm["tree"]["tree/transitions"] == 1100
    assert summary["explorer/restarts"] == 0


def test_cli_attaches_to_the_cluster_named_by_ray_address(two_nodes, tmp_path):
    """`rrt-ray run` with RAY_ADDRESS set: ray.init() attaches (no num_cpus) and actors use that cluster."""
    _, address = two_nodes
    cfg = tmp_path / "online.yaml"
    from rrt_ray.config import build_config

    cfg.write_text(build_config({}, {**ONLINE, "learner.updates": 100, "tree.n_samples": 400,
                                     "learner.eval_every": 100, "eval.episodes": 5}).to_yaml())
    env = {**os.environ, "RAY_ADDRESS": address}
    done = subprocess.run([sys.executable, "-m", "rrt_ray", "run", str(cfg), "--out", str(tmp_path / "run")],
                          cwd=Path(__file__).resolve().parents[2], env=env, capture_output=True, text=True,
                          timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Started a local Ray instance" not in done.stderr  # it attached instead
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["arms"]["rrt"]["env_steps"] == 700 and summary["explorer/restarts"] == 0
