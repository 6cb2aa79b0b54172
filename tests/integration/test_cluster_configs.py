"""Offline checks of everything under cluster/: no cloud credentials, no network.

* cluster/aws.yaml, cluster/onprem.yaml: through Ray's own launcher validator,
  `validate_config(prepare_config(...))` (ray/autoscaler/ray-schema.json plus Ray's
  own consistency checks), with sockets blocked and AWS credentials hidden, so it
  is proven to stay offline; plus the project's own rules (dashboard on loopback,
  torch CPU wheel installed before the package, token auth).
* cluster/runtime_env.yaml: through Ray's RuntimeEnv validation, plus a check of
  its top-level keys that Ray itself leaves open (unknown keys are taken as plugins).
* cluster/rayjob.yaml: against cluster/schema/rayjob.schema.json with jsonschema.
  That schema is hand-written: no copy of KubeRay's RayJob CRD ships in any
  package installed here (the ray wheel has KubeRay support code, not the CRD).
* cluster/submit.sh: `bash -n`, and its argument handling with a stand-in `ray`.
"""

from __future__ import annotations

import copy
import json
import os
import shlex
import socket
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
CLUSTER = REPO / "cluster"
LAUNCHER_YAMLS = ["aws.yaml", "onprem.yaml"]

ray_util = pytest.importorskip("ray.autoscaler._private.util")


def load(name: str) -> dict:
    with open(CLUSTER / name) as f:
        return yaml.safe_load(f)


@pytest.fixture
def offline(monkeypatch, tmp_path):
    """No network and no AWS credentials while the validator runs."""

    def refuse(*args, **kwargs):
        raise AssertionError(f"network access attempted: {args!r}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket, "getaddrinfo", refuse)
    for var in list(os.environ):
        if var.startswith("AWS_"):
            monkeypatch.delenv(var)
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "no-aws-config"))
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "no-aws-credentials"))
    boto_before = {m for m in sys.modules if m.split(".")[0] in ("boto3", "botocore")}
    yield
    boto_after = {m for m in sys.modules if m.split(".")[0] in ("boto3", "botocore")}
    assert boto_after == boto_before, "the validator imported boto3/botocore"


def ray_validate(config: dict) -> dict:
    prepared = ray_util.prepare_config(copy.deepcopy(config))
    ray_util.validate_config(prepared)
    return prepared


# --- cluster launcher YAMLs ------------------------------------------------------


@pytest.mark.parametrize("name", LAUNCHER_YAMLS)
def test_launcher_yaml_passes_rays_validator(name, offline):
    prepared = ray_validate(load(name))
    assert prepared["head_node_type"] in prepared["available_node_types"]
    assert prepared["auth_mode"] == "token"


@pytest.mark.parametrize("name", LAUNCHER_YAMLS)
@pytest.mark.parametrize(
    "mutation",
    [
        pytest.param(lambda c: c.update(setup_comands=[]), id="top-level-typo"),
        pytest.param(lambda c: c["auth"].update(ssh_usr="ubuntu"), id="auth-typo"),
        pytest.param(lambda c: c.update(auth_mode="tokens"), id="bad-auth-mode"),
        pytest.param(lambda c: c.update(idle_timeout_minutes="ten"), id="bad-type"),
        pytest.param(lambda c: c.update(docker={"imag": "rayproject/ray"}), id="docker-typo"),
    ],
)
def test_launcher_yaml_unknown_field_rejected(name, mutation, offline):
    config = load(name)
    mutation(config)
    with pytest.raises(jsonschema.ValidationError):
        ray_validate(config)


def test_aws_node_type_typo_rejected(offline):
    config = load("aws.yaml")
    config["available_node_types"]["ray.worker.cpu"]["min_worker"] = 1
    with pytest.raises(jsonschema.ValidationError, match="min_worker"):
        ray_validate(config)


def test_aws_head_node_type_must_exist(offline):
    config = load("aws.yaml")
    config["head_node_type"] = "ray.head.missing"
    with pytest.raises(ValueError, match="head_node_type"):
        ray_validate(config)


def _start_line(commands: list[str], needle: str) -> str:
    lines = [c for c in commands if needle in c]
    assert len(lines) == 1, commands
    return " ".join(lines[0].split())


@pytest.mark.parametrize("name", LAUNCHER_YAMLS)
def test_launcher_yaml_dashboard_on_loopback(name):
    config = load(name)
    head = _start_line(config["head_start_ray_commands"], "ray start --head")
    assert "--dashboard-host=127.0.0.1" in head
    assert "0.0.0.0" not in head
    assert "--disable-usage-stats" in head
    worker = _start_line(config["worker_start_ray_commands"], "ray start --address")
    assert "$RAY_HEAD_IP:6379" in worker


@pytest.mark.parametrize("name", LAUNCHER_YAMLS)
def test_launcher_yaml_installs_torch_cpu_first_then_package(name):
    setup = [" ".join(c.split()) for c in load(name)["setup_commands"]]
    torch = [i for i, c in enumerate(setup) if "torch==2.13.0" in c]
    assert len(torch) == 1, setup
    assert "--index-url https://download.pytorch.org/whl/cpu" in setup[torch[0]]
    package = [i for i, c in enumerate(setup) if c.endswith("pip install -q ~/rrt-ray")]
    assert len(package) == 1, setup
    assert torch[0] < package[0]
    # The repository reaches the nodes through file_mounts, minus the heavy dirs.
    config = load(name)
    assert config["file_mounts"] == {"~/rrt-ray": "."}
    assert {".venv", ".git", "results"} <= set(config["rsync_exclude"])


def test_aws_yaml_shape(offline):
    config = load("aws.yaml")
    assert config["provider"]["type"] == "aws"
    # No extra inbound rules: Ray's default security group opens only SSH.
    assert "security_group" not in config["provider"]
    types = ray_validate(config)["available_node_types"]
    workers = {k: v for k, v in types.items() if k != config["head_node_type"]}
    assert list(workers) == ["ray.worker.cpu"]
    assert "GPU" not in workers["ray.worker.cpu"]["resources"]
    assert workers["ray.worker.cpu"]["max_workers"] <= config["max_workers"]
    assert "boto3" in " ".join(config["head_setup_commands"])


def test_onprem_yaml_shape(offline):
    config = load("onprem.yaml")
    provider = config["provider"]
    assert provider["type"] == "local"
    # Placeholders: RFC 5737 documentation addresses, to be replaced.
    ips = [provider["head_ip"], *provider["worker_ips"]]
    assert all(ip.startswith("198.51.100.") for ip in ips), ips
    assert len(set(ips)) == len(ips)
    # Ray's launcher rejects node types in a local config; it makes its own one.
    assert "available_node_types" not in config
    prepared = ray_validate(config)
    assert prepared["max_workers"] == len(provider["worker_ips"])
    (node_type,) = prepared["available_node_types"].values()
    assert node_type["max_workers"] == len(provider["worker_ips"])


# --- runtime env -----------------------------------------------------------------


def _runtime_env_check(data: dict) -> None:
    from ray.runtime_env import RuntimeEnv

    unknown = set(data) - set(RuntimeEnv.known_fields)
    if unknown:
        raise ValueError(f"unknown runtime_env fields: {sorted(unknown)}")
    RuntimeEnv(**data)  # Ray's own type/field checks


def test_runtime_env_yaml_is_valid():
    data = load("runtime_env.yaml")
    _runtime_env_check(data)
    # working_dir comes from `--working-dir` on the command line.
    assert "working_dir" not in data
    assert {".venv", ".git", "results"} <= set(data["excludes"])
    assert data["env_vars"]["RAY_DEDUP_LOGS"] == "0"
    assert all(isinstance(v, str) for v in data["env_vars"].values())
    # pip installs the uploaded package itself.
    assert "${RAY_RUNTIME_ENV_CREATE_WORKING_DIR}" in data["pip"]["packages"]


@pytest.mark.parametrize(
    "mutation, error",
    [
        (lambda d: d.update(exclude=[".venv"]), ValueError),  # typo of `excludes`
        (lambda d: d["pip"].update(package=["x"]), ValueError),  # typo inside pip
        (lambda d: d["env_vars"].update(N=1), TypeError),  # env var values are strings
        (lambda d: d.update(excludes=".venv"), TypeError),  # a list, not a string
    ],
)
def test_runtime_env_yaml_mistakes_rejected(mutation, error):
    data = load("runtime_env.yaml")
    mutation(data)
    with pytest.raises(error):
        _runtime_env_check(data)


# --- KubeRay RayJob --------------------------------------------------------------

RAYJOB_SCHEMA_PATH = CLUSTER / "schema" / "rayjob.schema.json"


@pytest.fixture(scope="module")
def rayjob_validator():
    schema = json.loads(RAYJOB_SCHEMA_PATH.read_text())
    jsonschema.Draft7Validator.check_schema(schema)
    return jsonschema.Draft7Validator(schema)


def test_rayjob_manifest_matches_schema(rayjob_validator):
    manifest = load("rayjob.yaml")
    errors = [f"{list(e.absolute_path)}: {e.message}" for e in rayjob_validator.iter_errors(manifest)]
    assert errors == []


def test_rayjob_manifest_policy():
    import ray

    manifest = load("rayjob.yaml")
    spec = manifest["spec"]
    assert manifest["apiVersion"] == "ray.io/v1" and manifest["kind"] == "RayJob"
    assert spec["entrypoint"] == "rrt-ray sweep configs/sweeps/quick_k.yaml"
    cluster = spec["rayClusterSpec"]
    assert cluster["rayVersion"] == ray.__version__
    assert cluster["authOptions"]["mode"] == "token"
    head = cluster["headGroupSpec"]
    # Not exposed outside the Kubernetes cluster.
    assert head["serviceType"] == "ClusterIP"
    assert head.get("enableIngress") is False
    assert len(cluster["workerGroupSpecs"]) >= 1
    pods = [head["template"]] + [g["template"] for g in cluster["workerGroupSpecs"]]
    for pod in pods:
        for container in pod["spec"]["containers"]:
            for kind in ("requests", "limits"):
                assert {"cpu", "memory"} <= set(container["resources"][kind]), container
    # All rayStartParams values are strings (a map[string]string in KubeRay).
    for params in [head["rayStartParams"]] + [g["rayStartParams"] for g in cluster["workerGroupSpecs"]]:
        assert all(isinstance(v, str) for v in params.values()), params
    # The runtime env inside is a valid Ray runtime env. Its working_dir is a path in
    # the image (Ray checks that it exists, so it is checked apart here).
    runtime_env = yaml.safe_load(spec["runtimeEnvYAML"])
    assert runtime_env.pop("working_dir") == "/home/ray/rrt-ray"
    assert {".venv", ".git", "results"} <= set(runtime_env["excludes"])
    _runtime_env_check(runtime_env)


def _worker_container(m):
    return m["spec"]["rayClusterSpec"]["workerGroupSpecs"][0]["template"]["spec"]["containers"][0]


@pytest.mark.parametrize(
    "mutation",
    [
        pytest.param(lambda m: m["spec"].update(entrypont="x"), id="spec-typo"),
        pytest.param(
            lambda m: m["spec"]["rayClusterSpec"]["headGroupSpec"].update(servicetype="ClusterIP"),
            id="head-group-typo",
        ),
        pytest.param(lambda m: _worker_container(m).update(resource={}), id="container-typo"),
        pytest.param(
            lambda m: _worker_container(m)["resources"]["limits"].update(cpu="4 cores"),
            id="bad-quantity",
        ),
        pytest.param(
            lambda m: _worker_container(m)["resources"].update(limit={"cpu": "1"}),
            id="resources-typo",
        ),
        pytest.param(lambda m: m.update(apiVersion="ray.io/v1alpha1"), id="old-api-version"),
        pytest.param(lambda m: m["spec"].update(submissionMode="Batch"), id="bad-enum"),
        pytest.param(lambda m: m["spec"]["rayClusterSpec"].pop("headGroupSpec"), id="no-head"),
        pytest.param(
            lambda m: m["spec"]["rayClusterSpec"]["workerGroupSpecs"][0].pop("groupName"),
            id="no-group-name",
        ),
        pytest.param(lambda m: m["metadata"].update(name="RRT_Ray"), id="bad-name"),
    ],
)
def test_rayjob_manifest_mistakes_rejected(rayjob_validator, mutation):
    manifest = load("rayjob.yaml")
    mutation(manifest)
    with pytest.raises(jsonschema.ValidationError):
        rayjob_validator.validate(manifest)


# --- submit.sh -------------------------------------------------------------------

SUBMIT = CLUSTER / "submit.sh"


def test_submit_sh_syntax():
    r = subprocess.run(["bash", "-n", str(SUBMIT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    text = SUBMIT.read_text()
    assert text.startswith("#!/usr/bin/env bash\n")
    assert "set -euo pipefail" in text


def _run_submit(tmp_path, args, env_extra=None):
    """Run submit.sh with a stand-in `ray` that prints its argv as JSON."""
    fake_bin = tmp_path / "bin"
    fake_bin.mkdir(exist_ok=True)
    fake = fake_bin / "ray"
    fake.write_text(
        f"#!{sys.executable}\nimport json, os, sys\n"
        "print(json.dumps({'argv': sys.argv[1:], 'cwd': os.getcwd()}))\n"
    )
    fake.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_ADDRESS", "RUNTIME_ENV", "SUBMIT_OPTS")}
    env["PATH"] = f"{fake_bin}{os.pathsep}{env['PATH']}"
    env.update(env_extra or {})
    r = subprocess.run(
        ["bash", str(SUBMIT), *args], env=env, capture_output=True, text=True, cwd=tmp_path
    )
    return r


def test_submit_sh_default_command(tmp_path):
    r = _run_submit(tmp_path, [])
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert Path(out["cwd"]).resolve() == REPO  # the repo root is the working_dir
    assert out["argv"] == shlex.split(
        "job submit --address http://127.0.0.1:8265 --working-dir . "
        "--runtime-env cluster/runtime_env.yaml -- rrt-ray sweep configs/sweeps/quick_k.yaml"
    )


def test_submit_sh_overrides(tmp_path):
    r = _run_submit(
        tmp_path,
        ["configs/sweeps/other.yaml"],
        {"RAY_ADDRESS": "http://10.0.0.5:8265", "SUBMIT_OPTS": "--no-wait --submission-id s1"},
    )
    assert r.returncode == 0, r.stderr
    argv = json.loads(r.stdout)["argv"]
    assert argv[:4] == ["job", "submit", "--address", "http://10.0.0.5:8265"]
    assert argv[: argv.index("--")][-3:] == ["--no-wait", "--submission-id", "s1"]
    assert argv[argv.index("--") + 1 :] == ["rrt-ray", "sweep", "configs/sweeps/other.yaml"]

    r = _run_submit(tmp_path, ["--", "python", "-c", "print('a b')"])
    assert r.returncode == 0, r.stderr
    argv = json.loads(r.stdout)["argv"]
    assert argv[argv.index("--") + 1 :] == ["python", "-c", "print('a b')"]

    r = _run_submit(tmp_path, ["--"])
    assert r.returncode == 2
