"""A real, private, local Ray head node for integration tests.

``ray_head()`` starts ``ray start --head --block`` from this venv's ``ray`` binary as a
subprocess in a session of its own, with

* its own temp root (``RAY_TMPDIR`` and ``--temp-dir``), short enough for Ray's
  107-character Unix-socket limit, so nothing lands in ``/tmp/ray`` and no other
  Ray instance on the machine is found or disturbed;
* its own free ports for every listener Ray lets us choose (GCS, dashboard, Ray
  client server, node/object manager, dashboard agent HTTP and gRPC, metrics
  export, runtime-env agent, and a worker port range);
* the dashboard (and with it the job server) bound to 127.0.0.1
  (``--dashboard-host``). The GCS and raylet still listen on the node's own IP:
  Ray resolves ``--node-ip-address=127.0.0.1`` to it anyway;
* token authentication on by default, with a token file of its own
  (``RAY_AUTH_TOKEN_PATH``), so it neither reads nor writes ``~/.ray/auth_token``.
  Ray 2.61 treats an unset ``RAY_AUTH_MODE`` as ``token``; a head started with no
  token aborts.

It waits until the dashboard's job server answers, yields a ``RayHead`` (the
dashboard address and the environment a client subprocess needs), and on exit
sends SIGTERM, then SIGKILL, to the process group it started, by its id, and then
to any process still carrying its temp root on its command line. It never runs
``ray stop`` (that kills every Ray process on the machine by name).

The head dies with the process that started it, even when that process is killed
(a pytest ended by a timeout): the ``ray start`` leader gets a parent-death signal
(``prctl(PR_SET_PDEATHSIG, SIGTERM)`` in its preexec, Linux), and a watchdog process
in a session of its own (``python ray_head.py --watchdog PARENT START PGID``) stops the
whole group the same way ``_stop`` does once the parent is gone, then exits.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Mapping

# Ray 2.61 puts Unix sockets at <temp root>/session_<date>_<time>_<us>_<pid>/sockets/
# dash_<Module>Head: up to ~70 characters after the root (7-digit pids), against
# the 107 characters a socket path may have.
MAX_TEMP_ROOT_LEN = 37

_PORT_NAMES = (
    "gcs",
    "dashboard",
    "ray_client_server",
    "node_manager",
    "object_manager",
    "dashboard_agent_listen",
    "dashboard_agent_grpc",
    "metrics_export",
    "runtime_env_agent",
)
WORKER_PORT_RANGE = 60  # workers each take one; 2 CPUs need far fewer


@dataclass
class RayHead:
    """What a test needs to talk to the head it started."""

    dashboard_url: str  # http://127.0.0.1:<port>, for `ray job ... --address`
    gcs_address: str  # 127.0.0.1:<port>, for ray.init(address=...)
    temp_root: Path
    ports: dict[str, int]
    env: dict[str, str]  # environment for client subprocesses (PATH, auth)
    token: str | None  # None when token auth is disabled
    pid: int  # the `ray start --block` process; also its process-group id
    log_file: Path  # stdout+stderr of `ray start`
    extra: dict = field(default_factory=dict)

    def auth_headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}


def venv_bin() -> Path:
    """The bin dir of the interpreter running the tests (the project venv)."""
    return Path(sys.executable).parent


def ray_executable() -> str:
    candidate = venv_bin() / "ray"
    if candidate.exists():
        return str(candidate)
    found = shutil.which("ray")
    if not found:
        raise RuntimeError("no `ray` executable next to sys.executable or on PATH")
    return found


def _port_is_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("", port))
        except OSError:
            return False
    return True


def pick_free_ports(names=_PORT_NAMES) -> dict[str, int]:
    """Distinct free TCP ports, one per name, plus a free worker-port block.

    Single ports come from the kernel (bind to 0, all kept open until every one is
    chosen, so none repeats). The worker block is taken below Linux's ephemeral
    range (32768+), where the kernel does not hand out ports on its own.
    """
    held: list[socket.socket] = []
    ports: dict[str, int] = {}
    try:
        for name in names:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("", 0))
            held.append(s)
            ports[name] = s.getsockname()[1]
    finally:
        for s in held:
            s.close()
    taken = set(ports.values())
    rng = random.Random()
    for _ in range(200):
        lo = rng.randrange(20000, 32000 - WORKER_PORT_RANGE)
        block = range(lo, lo + WORKER_PORT_RANGE)
        if taken.isdisjoint(block) and all(_port_is_free(p) for p in block):
            ports["min_worker"] = lo
            ports["max_worker"] = lo + WORKER_PORT_RANGE - 1
            return ports
    raise RuntimeError("no free block of worker ports found")


def _short_temp_root(base_dir: Path | None) -> tuple[Path, bool]:
    """A fresh, short directory for RAY_TMPDIR; True if we made it (and remove it).

    base_dir itself when it is empty (e.g. ``tmp_path_factory.mktemp("rh")``) and
    short enough; else a fresh dir inside it; else a fresh ``/tmp/rayhead-*``.
    """
    if base_dir is not None:
        base_dir = Path(base_dir).resolve()
        base_dir.mkdir(parents=True, exist_ok=True)
        if not any(base_dir.iterdir()) and len(str(base_dir)) <= MAX_TEMP_ROOT_LEN:
            return base_dir, False
        if len(str(base_dir)) + 10 <= MAX_TEMP_ROOT_LEN:
            return Path(tempfile.mkdtemp(prefix="r", dir=base_dir)), False
    return Path(tempfile.mkdtemp(prefix="rayhead-", dir="/tmp")), True


def _client_env(
    temp_root: Path, token_path: Path | None, extra_env: Mapping[str, str] | None
) -> dict[str, str]:
    env = dict(os.environ)
    for var in ("RAY_ADDRESS", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE"):
        env.pop(var, None)
    # A bare `python`/`rrt-ray` entrypoint is resolved on the cluster's PATH.
    env["PATH"] = os.pathsep.join([str(venv_bin()), env.get("PATH", "")])
    env["RAY_TMPDIR"] = str(temp_root)
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    if token_path is not None:
        env["RAY_AUTH_MODE"] = "token"
        env["RAY_AUTH_TOKEN_PATH"] = str(token_path)
    else:
        env["RAY_AUTH_MODE"] = "disabled"
    if extra_env:
        env.update(extra_env)
    return env


def _http_ok(url: str, headers: Mapping[str, str], timeout: float = 2.0) -> bool:
    req = urllib.request.Request(url, headers=dict(headers))
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return 200 <= resp.status < 300
    except (urllib.error.URLError, OSError, ValueError):
        return False


def _job_agent_ready(url: str, headers: Mapping[str, str]) -> bool:
    """The job server answers before a node's job agent is up ("No available agent to submit job");
    a no-op submission is accepted only once one is."""
    body = json.dumps({"entrypoint": "true", "submission_id": f"agent-probe-{time.time_ns()}"}).encode()
    req = urllib.request.Request(f"{url}/api/jobs/", data=body, method="POST",
                                 headers={**dict(headers), "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return 200 <= resp.status < 300
    except (urllib.error.URLError, OSError, ValueError):
        return False


def _tail(path: Path, n: int = 4000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


def _diagnostics(head: RayHead) -> str:
    parts = [f"--- {head.log_file} ---\n{_tail(head.log_file)}"]
    logs = head.temp_root / "session_latest" / "logs"
    for name in ("gcs_server.err", "raylet.err", "dashboard.log", "dashboard.err"):
        p = logs / name
        if p.exists():
            parts.append(f"--- {p} ---\n{_tail(p, 2000)}")
    return "\n".join(parts)


def our_processes(pgid: int, temp_root: Path) -> list[tuple[int, str]]:
    """Live processes that are ours: in the process group we started, or carrying our
    (unique) temp root on their command line. Zombies are not counted."""
    found = []
    marker = str(temp_root)
    me = os.getpid()
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        pid = int(entry)
        if pid == me:
            continue
        try:
            with open(f"/proc/{pid}/stat", "rb") as f:
                stat = f.read().decode(errors="replace")
            # fields after the ")" that closes the command name: state ppid pgrp ...
            rest = stat.rsplit(")", 1)[1].split()
            state, proc_pgid = rest[0], int(rest[2])
            if state == "Z":
                continue
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmdline = f.read().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if proc_pgid == pgid or marker in cmdline:
            found.append((pid, cmdline.strip()[:200]))
    return found


def _wait_gone(proc: subprocess.Popen, pgid: int, temp_root: Path, secs: float) -> bool:
    deadline = time.monotonic() + secs
    while True:
        proc.poll()
        if proc.returncode is not None and not our_processes(pgid, temp_root):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.2)


def _stop(proc: subprocess.Popen, pgid: int, temp_root: Path, grace_s: float) -> str:
    """SIGTERM the `ray start --block` leader (it shuts its node down in order, ~2 s),
    then SIGTERM, then SIGKILL, the whole process group; then SIGKILL any process
    that left the group but still names our temp root. All by process id.

    (SIGTERM to the whole group at once is slower: the raylet and agents then wait
    ~30 s for each other.)"""
    with contextlib.suppress(ProcessLookupError):
        os.kill(proc.pid, signal.SIGTERM)
    if _wait_gone(proc, pgid, temp_root, grace_s):
        return "SIGTERM to leader"
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGTERM)
    if _wait_gone(proc, pgid, temp_root, 5.0):
        return "SIGTERM to group"
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGKILL)
    for pid, _ in our_processes(pgid, temp_root):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)
    _wait_gone(proc, pgid, temp_root, 10.0)
    return "SIGKILL"


def _die_with_parent() -> None:
    """preexec_fn: SIGTERM this child when the thread that started it dies (Linux prctl)."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().decode(errors="replace").rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _start_time(pid: int) -> str | None:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().decode(errors="replace").rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def start_watchdog(parent: int, pgid: int, temp_root: Path) -> subprocess.Popen:
    """A process that outlives `parent` and stops the head's group once `parent` is gone (`--watchdog PARENT
    START PGID`, the temp root in RAY_HEAD_WATCHDOG_ROOT)."""
    return subprocess.Popen(
        [sys.executable, str(Path(__file__).resolve()), "--watchdog", str(parent), str(_start_time(parent)), str(pgid)],
        # the root by environment, not on the command line: our_processes() finds processes by it there
        env={**os.environ, "RAY_HEAD_WATCHDOG_ROOT": str(temp_root)},
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,  # a signal to the test's own process group does not reach it
    )


def watchdog(parent: int, parent_start: str, pgid: int, temp_root: Path, poll_s: float = 0.5) -> str:
    """Wait until `parent` (that very process: its start time guards against a reused pid) is gone or the head's
    group has ended; in the first case stop the group: SIGTERM the leader, then SIGKILL what is left, by id."""
    while True:
        if not our_processes(pgid, temp_root):
            return "head already gone"
        if not _alive(parent) or _start_time(parent) != parent_start:
            break
        time.sleep(poll_s)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pgid, signal.SIGTERM)  # the `ray start --block` leader: its id is the group's
    deadline = time.monotonic() + 15
    while our_processes(pgid, temp_root) and time.monotonic() < deadline:
        time.sleep(0.2)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGKILL)
    for pid, _ in our_processes(pgid, temp_root):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    return "stopped the head"


@contextlib.contextmanager
def ray_head(
    base_dir: Path | str | None = None,
    *,
    num_cpus: int = 2,
    token_auth: bool = True,
    extra_env: Mapping[str, str] | None = None,
    startup_timeout_s: float = 90.0,
    shutdown_grace_s: float = 10.0,
) -> Iterator[RayHead]:
    """Start a private local Ray head; yield a RayHead; stop it by process group.

    base_dir: the temp root, or where to make it (e.g.
    ``tmp_path_factory.mktemp("rh")``); if that would be too long for Ray's socket
    paths, a fresh dir under /tmp is used instead and removed afterwards.
    """
    temp_root, remove_root = _short_temp_root(Path(base_dir) if base_dir else None)
    token = secrets.token_hex(32) if token_auth else None
    token_path = None
    if token is not None:
        token_path = temp_root / "auth_token"
        token_path.write_text(token)
        token_path.chmod(0o600)
    env = _client_env(temp_root, token_path, extra_env)
    ports = pick_free_ports()
    log_file = temp_root / "ray_start.log"
    cmd = [
        ray_executable(),
        "start",
        "--head",
        "--block",
        f"--num-cpus={num_cpus}",
        "--include-dashboard=true",
        "--dashboard-host=127.0.0.1",
        "--disable-usage-stats",
        f"--temp-dir={temp_root}",
        f"--port={ports['gcs']}",
        f"--dashboard-port={ports['dashboard']}",
        f"--ray-client-server-port={ports['ray_client_server']}",
        f"--node-manager-port={ports['node_manager']}",
        f"--object-manager-port={ports['object_manager']}",
        f"--dashboard-agent-listen-port={ports['dashboard_agent_listen']}",
        f"--dashboard-agent-grpc-port={ports['dashboard_agent_grpc']}",
        f"--metrics-export-port={ports['metrics_export']}",
        f"--runtime-env-agent-port={ports['runtime_env_agent']}",
        f"--min-worker-port={ports['min_worker']}",
        f"--max-worker-port={ports['max_worker']}",
    ]
    log_fh = open(log_file, "wb")
    proc = subprocess.Popen(
        cmd,
        env=env,
        cwd=temp_root,
        stdin=subprocess.DEVNULL,
        stdout=log_fh,
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group, id == proc.pid
        preexec_fn=_die_with_parent,  # and it dies with us, even when we are killed
    )
    pgid = proc.pid
    guard = start_watchdog(os.getpid(), pgid, temp_root)
    head = RayHead(
        dashboard_url=f"http://127.0.0.1:{ports['dashboard']}",
        gcs_address=f"127.0.0.1:{ports['gcs']}",
        temp_root=temp_root,
        ports=ports,
        env=env,
        token=token,
        pid=proc.pid,
        log_file=log_file,
        extra={"cmd": cmd},
    )
    try:
        t0 = time.monotonic()
        deadline = t0 + startup_timeout_s
        headers = head.auth_headers()
        while True:
            if proc.poll() is not None:
                raise RuntimeError(
                    f"`ray start` exited with {proc.returncode} before the job "
                    f"server answered\n{_diagnostics(head)}"
                )
            # /api/version is served by the dashboard head; /api/jobs/ by its job
            # module, which is what `ray job submit` talks to.
            if (
                _http_ok(f"{head.dashboard_url}/api/version", headers)
                and _http_ok(f"{head.dashboard_url}/api/jobs/", headers)
                and _job_agent_ready(head.dashboard_url, headers)
            ):
                break
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"job server at {head.dashboard_url} did not answer within "
                    f"{startup_timeout_s:.0f} s\n{_diagnostics(head)}"
                )
            time.sleep(0.5)
        head.extra["startup_s"] = time.monotonic() - t0
        yield head
    finally:
        t_stop = time.monotonic()
        head.extra["stopped_by"] = _stop(proc, pgid, temp_root, shutdown_grace_s)
        head.extra["stop_s"] = time.monotonic() - t_stop
        log_fh.close()
        head.extra["survivors"] = our_processes(pgid, temp_root)
        with contextlib.suppress(subprocess.TimeoutExpired):
            guard.wait(timeout=5)  # it sees the group gone and exits
        if guard.poll() is None:
            guard.kill()
            guard.wait()
        t_clean = time.monotonic()
        if not head.extra["survivors"]:
            if remove_root:
                shutil.rmtree(temp_root, ignore_errors=True)
            else:
                # Keep the logs; drop unpacked working dirs and pip virtualenvs
                # (a runtime env's virtualenv clones the whole venv: GBs).
                for d in temp_root.glob("session_*/runtime_resources"):
                    shutil.rmtree(d, ignore_errors=True)
        head.extra["cleanup_s"] = time.monotonic() - t_clean


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--watchdog":
        watchdog(int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), Path(os.environ["RAY_HEAD_WATCHDOG_ROOT"]))
