"""`rrt-ray ARGV` in this process, for the tests whose point is the CLI's logic (its checks and messages), not a
fresh process: one import of torch for all of them instead of one per call. The tests that are about a real
process (start-up, signals, exit codes as a shell sees them, import-time noise on stderr) keep `python -m rrt_ray`.
"""

from __future__ import annotations

import signal

import pytest


@pytest.fixture
def cli_main(monkeypatch, capsys):
    """call(*argv, cwd=None) -> (exit code, stdout, stderr) of `rrt_ray.cli.main(argv)` run from cwd."""
    from rrt_ray import cli as rrt_cli

    def call(*argv, cwd=None) -> tuple[int, str, str]:
        if cwd is not None:
            monkeypatch.chdir(cwd)
        _disconnect_ray()  # a fresh `rrt-ray` process sees no Ray: an earlier test's would count as a cluster
        sigterm = signal.getsignal(signal.SIGTERM)  # main() installs its own handler: give pytest's back
        capsys.readouterr()
        try:
            code = rrt_cli.main([str(a) for a in argv])
        except SystemExit as exit_:
            code = exit_.code
        finally:
            signal.signal(signal.SIGTERM, sigterm)
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return call


def _disconnect_ray() -> None:
    import sys

    if "ray" in sys.modules:
        import ray

        if ray.is_initialized():
            ray.shutdown()
