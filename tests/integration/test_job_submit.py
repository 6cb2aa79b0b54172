"""`ray job submit` against a REAL local Ray head (see ray_head.py).

The job is submitted with the `ray` CLI as a subprocess, exactly as a user would,
with the repository as its working_dir (minus .venv/.git/results), and must end
SUCCEEDED and leave its result in the output directory passed on its command line.

ENTRYPOINT is the placeholder job; swap it for `rrt-ray sweep <tiny sweep>` (and
check_result for what the sweep writes) once the CLI exists.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ray_head import our_processes, ray_head  # noqa: E402

REPO = Path(__file__).resolve().parents[2]

# The job's command line; the test appends the absolute output directory to it.
# A bare `python` is resolved on the cluster's PATH: ray_head puts the venv's bin
# dir first there.
ENTRYPOINT = [
    "python",
    "-c",
    "import ray, os, json, pathlib, sys; "
    "ray.init(); "
    "out = pathlib.Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True); "
    "(out / 'cluster_resources.json').write_text(json.dumps({"
    "'cluster_resources': ray.cluster_resources(), "
    "'cwd': os.getcwd(), "
    "'has_pyproject': os.path.exists('pyproject.toml'), "
    "'has_venv': os.path.exists('.venv'), "
    "'has_git': os.path.exists('.git')})); "
    "print('RRT_RAY_JOB_DONE', out)",
]

# Keep the working_dir upload small; same list as cluster/runtime_env.yaml.
RUNTIME_ENV = {
    "excludes": [
        ".venv",
        ".git",
        "results",
        "**/__pycache__",
        ".pytest_cache",
        "*.egg-info",
        "build",
    ],
    "env_vars": {"RAY_DEDUP_LOGS": "0"},
}

SUBMIT_TIMEOUT_S = 300


def check_result(out_dir: Path) -> None:
    """What ENTRYPOINT must have written."""
    data = json.loads((out_dir / "cluster_resources.json").read_text())
    assert data["cluster_resources"]["CPU"] == 2.0
    # The job ran inside the uploaded copy of the repo, not in the repo itself...
    assert Path(data["cwd"]).resolve() != REPO
    assert data["has_pyproject"]
    # ...and the excludes kept the heavy directories out of it.
    assert not data["has_venv"]
    assert not data["has_git"]


def _ray(head, *args: str, timeout: float = 60, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["ray", *args],
        env=env if env is not None else head.env,
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )


def _ps_lines_of(pgid: int, root: Path) -> list[str]:
    """`ps` lines of live processes in our process group or naming our temp root.
    Zombies (stat Z) are left out: they are dead, only waiting for PID 1 to reap."""
    ps = subprocess.run(["ps", "-eo", "pid,pgid,stat,args"], capture_output=True, text=True)
    return [
        line
        for line in ps.stdout.splitlines()[1:]
        if (line.split()[1] == str(pgid) or str(root) in line)
        and not line.split()[2].startswith("Z")
    ]


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    with ray_head(tmp_path_factory.mktemp("rh")) as h:
        assert _ps_lines_of(h.pid, h.temp_root), "the head should be running"
        yield h
    # After the context: nothing of ours survives, by /proc and by `ps`.
    assert h.extra["survivors"] == [], h.extra["survivors"]
    assert our_processes(h.pid, h.temp_root) == []
    assert _ps_lines_of(h.pid, h.temp_root) == []
    print(
        f"head up in {h.extra['startup_s']:.1f}s, down in {h.extra['stop_s']:.1f}s "
        f"({h.extra['stopped_by']}), temp files removed in {h.extra['cleanup_s']:.1f}s"
    )


@pytest.mark.ray
def test_job_submit_succeeds_and_writes_result(head, tmp_path):
    out_dir = tmp_path / "job_out"
    submission_id = f"rrt-ray-test-{int(time.time() * 1000)}"
    t0 = time.monotonic()
    r = _ray(
        head,
        "job",
        "submit",
        "--address",
        head.dashboard_url,
        "--submission-id",
        submission_id,
        "--working-dir",
        str(REPO),
        "--runtime-env-json",
        json.dumps(RUNTIME_ENV),
        "--",
        *ENTRYPOINT,
        str(out_dir),
        timeout=SUBMIT_TIMEOUT_S,
    )
    elapsed = time.monotonic() - t0
    log = f"exit {r.returncode} after {elapsed:.1f}s\n--- stdout ---\n{r.stdout}\n--- stderr ---\n{r.stderr}"
    assert r.returncode == 0, log
    assert "RRT_RAY_JOB_DONE" in r.stdout, log
    assert f"Job '{submission_id}' succeeded" in r.stdout, log

    status = _ray(head, "job", "status", "--address", head.dashboard_url, submission_id)
    assert status.returncode == 0, status.stderr
    assert f"Job '{submission_id}' succeeded" in status.stdout, status.stdout
    # The same through the REST API the CLI wraps: the JobStatus enum itself.
    req = urllib.request.Request(
        f"{head.dashboard_url}/api/jobs/{submission_id}", headers=head.auth_headers()
    )
    with urllib.request.urlopen(req, timeout=10) as resp:
        assert json.load(resp)["status"] == "SUCCEEDED"

    logs = _ray(head, "job", "logs", "--address", head.dashboard_url, submission_id)
    assert "RRT_RAY_JOB_DONE" in logs.stdout, logs.stdout + logs.stderr

    check_result(out_dir)


@pytest.mark.ray
def test_failing_job_exits_nonzero(head):
    r = _ray(
        head,
        "job",
        "submit",
        "--address",
        head.dashboard_url,
        "--",
        "python",
        "-c",
        "import sys; sys.exit(3)",
        timeout=SUBMIT_TIMEOUT_S,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert "failed" in r.stdout.lower(), r.stdout


@pytest.mark.ray
def test_token_auth_is_enforced(head):
    """The head runs with RAY_AUTH_MODE=token: a client with no token, or the wrong
    one, is turned away; an HTTP request needs `Authorization: Bearer <token>`."""
    no_token = dict(head.env)
    no_token.pop("RAY_AUTH_TOKEN_PATH")
    no_token["HOME"] = str(head.temp_root)  # no ~/.ray/auth_token to fall back to
    r = _ray(head, "job", "list", "--address", head.dashboard_url, env=no_token)
    assert r.returncode != 0
    assert "AuthenticationError" in r.stderr or "token" in r.stderr.lower(), r.stderr

    wrong = dict(no_token)
    wrong["RAY_AUTH_TOKEN"] = "0" * 64
    r = _ray(head, "job", "list", "--address", head.dashboard_url, env=wrong)
    assert r.returncode != 0, r.stdout

    def status_of(headers):
        req = urllib.request.Request(f"{head.dashboard_url}/api/jobs/", headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                return resp.status
        except urllib.error.HTTPError as e:
            return e.code

    assert status_of({}) == 401
    assert status_of({"Authorization": "Bearer " + "0" * 64}) == 403
    assert status_of(head.auth_headers()) == 200
    # Health checks stay open (for load balancers / Kubernetes probes).
    req = urllib.request.Request(f"{head.dashboard_url}/api/gcs_healthz")
    with urllib.request.urlopen(req, timeout=10) as resp:
        assert resp.status == 200


@pytest.mark.ray
def test_dashboard_bound_to_loopback_only(head):
    """--dashboard-host=127.0.0.1: the job server listens on loopback only."""
    port = head.ports["dashboard"]
    listeners = Path("/proc/net/tcp").read_text().splitlines()[1:]
    local = []
    for line in listeners:
        fields = line.split()
        addr, state = fields[1], fields[3]
        ip_hex, port_hex = addr.split(":")
        if state == "0A" and int(port_hex, 16) == port:  # 0A = LISTEN
            local.append(ip_hex)
    assert local, f"nothing listens on {port}"
    assert set(local) == {"0100007F"}, local  # 127.0.0.1, little-endian hex


# Reports where `rrt-ray` and the package come from inside the job.
PROBE = (
    "import json, os, shutil, sys, rrt_ray; "
    "json.dump({'rrt_ray_script': shutil.which('rrt-ray'), 'prefix': sys.prefix, "
    "'rrt_ray_file': rrt_ray.__file__, 'dedup': os.environ.get('RAY_DEDUP_LOGS')}, "
    "open(sys.argv[1], 'w'))"
)


@pytest.mark.ray
@pytest.mark.slow
def test_submit_sh_with_runtime_env_yaml_installs_package(head, tmp_path):
    """cluster/submit.sh with cluster/runtime_env.yaml, for real: Ray builds the job's
    virtualenv (a clone of the cluster's Python) and pip-installs the uploaded repo
    into it, so `rrt-ray` is on the job's PATH. ~30 s here, all of it the clone."""
    out = tmp_path / "probe.json"
    env = dict(head.env)
    env["RAY_ADDRESS"] = head.dashboard_url
    r = subprocess.run(
        ["bash", str(REPO / "cluster" / "submit.sh"), "--", "python", "-c", PROBE, str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd="/",
    )
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    data = json.loads(out.read_text())
    assert data["dedup"] == "0"
    assert "/runtime_resources/pip/" in data["prefix"], data
    assert data["rrt_ray_script"] == str(Path(data["prefix"]) / "bin" / "rrt-ray"), data
    # The code imported is the uploaded copy (working_dir is first on PYTHONPATH).
    assert "/runtime_resources/working_dir_files/" in data["rrt_ray_file"], data


@pytest.mark.ray
def test_tiny_sweep_via_job_submit_matches_direct_sweep(head, tmp_path, ray_local, monkeypatch, capsys):
    """`ray job submit -- rrt-ray sweep` on a real head gives the same result table as `rrt-ray sweep` here.
    The direct sweep is `rrt-ray sweep`'s main() in this process, on the tier's local Ray (2 CPUs, as a fresh
    process would start), run while the job runs on the head: the two waited one after the other before."""
    from rrt_ray import cli as rrt_cli

    job_out = tmp_path / "job_sweep"
    submission_id = f"rrt-ray-sweep-{int(time.time() * 1000)}"
    job = subprocess.Popen(["ray", "job", "submit", "--address", head.dashboard_url, "--submission-id", submission_id,
                            "--working-dir", str(REPO), "--runtime-env-json", json.dumps(RUNTIME_ENV), "--",
                            "rrt-ray", "sweep", "configs/sweeps/tiny.yaml", "--out", str(job_out)],
                           env=head.env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        direct_out = tmp_path / "direct_sweep"
        monkeypatch.chdir(REPO)
        sigterm = signal.getsignal(signal.SIGTERM)  # main() installs its own handler: give pytest's back
        try:
            code = rrt_cli.main(["sweep", "configs/sweeps/tiny.yaml", "--out", str(direct_out)])
        finally:
            signal.signal(signal.SIGTERM, sigterm)
        direct_log = capsys.readouterr()
        assert code == 0, direct_log.err[-4000:]
        stdout, stderr = job.communicate(timeout=SUBMIT_TIMEOUT_S)
    finally:
        if job.poll() is None:
            job.kill()
            job.communicate()
    log = f"exit {job.returncode}\n--- stdout ---\n{stdout[-4000:]}\n--- stderr ---\n{stderr[-4000:]}"
    assert job.returncode == 0, log
    assert f"Job '{submission_id}' succeeded" in stdout, log
    summaries = sorted(job_out.glob("tiny/*/run/summary.json"))
    assert len(summaries) == 3, log  # rrt x K in {1, 5}, dqn once
    job_table = (job_out / "tiny" / "report" / "report.csv").read_text()
    assert (direct_out / "tiny" / "report" / "report.csv").read_text() == job_table


# A plug-in env by `module:EnvId` (examples/rooms_env.py), tiny: the job's driver and its explorer actor
# both import the module, found through the job's PYTHONPATH (relative to the uploaded working_dir).
ROOMS_TINY = ["tree.n_samples=100", "learner.updates=20", "learner.eval_every=10", "learner.batch_size=32",
              "eval.episodes=2", "eval.validation_episodes=2", "network.hidden=[32]", "explorer.grow_chunk=25",
              "explorer.num_actors=1", "run.arms=[rrt]"]  # the arm whose actor imports the module


@pytest.mark.ray
def test_plugin_env_by_module_id_via_job_submit(head, tmp_path):
    out = tmp_path / "rooms"
    runtime_env = {**RUNTIME_ENV, "env_vars": {**RUNTIME_ENV["env_vars"], "PYTHONPATH": "examples"}}
    submission_id = f"rrt-ray-rooms-{int(time.time() * 1000)}"
    sets = [a for kv in ROOMS_TINY for a in ("--set", kv)]
    r = _ray(head, "job", "submit", "--address", head.dashboard_url, "--submission-id", submission_id,
             "--working-dir", str(REPO), "--runtime-env-json", json.dumps(runtime_env), "--",
             "rrt-ray", "run", "examples/rooms.yaml", *sets, "--out", str(out), timeout=SUBMIT_TIMEOUT_S)
    log = f"exit {r.returncode}\n--- stdout ---\n{r.stdout[-4000:]}\n--- stderr ---\n{r.stderr[-4000:]}"
    assert r.returncode == 0, log
    assert f"Job '{submission_id}' succeeded" in r.stdout, log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "rooms_env:Rooms-v0" and summary["explorer/restarts"] == 0
    assert summary["arms"]["rrt"]["tree"]["tree/transitions"] == 100
