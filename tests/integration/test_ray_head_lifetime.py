"""The test suite's own Ray head dies with the process that started it, even when that process is killed
(as a pytest ended by a timeout is): nothing of it is left running, orphaned, holding CPUs."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from ray_head import our_processes  # noqa: E402

PARENT = f"""
import json, sys, time
sys.path.insert(0, {str(HERE)!r})
from ray_head import ray_head
with ray_head(sys.argv[1], token_auth=False) as h:
    print(json.dumps({{"pgid": h.pid, "root": str(h.temp_root)}}), flush=True)
    time.sleep(600)
"""


@pytest.mark.ray
def test_head_dies_with_a_killed_parent(tmp_path_factory):
    root = tmp_path_factory.mktemp("rh")
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(root)], stdout=subprocess.PIPE, text=True,
                              start_new_session=True)
    try:
        line = parent.stdout.readline()
        assert line, "the parent exited before its head was up"
        head = json.loads(line)
        pgid, temp_root = head["pgid"], Path(head["root"])
        assert our_processes(pgid, temp_root), "the head is not running"
        os.kill(parent.pid, signal.SIGKILL)  # no finally, no atexit: only the head's own ties can end it
        parent.wait()
        deadline = time.monotonic() + 60
        while our_processes(pgid, temp_root) and time.monotonic() < deadline:
            time.sleep(0.5)
        left = our_processes(pgid, temp_root)
        assert not left, f"orphaned after the parent died: {left}"
    finally:
        if parent.poll() is None:
            parent.kill()
