import os
import signal

import numpy as np
import pytest
import torch

os.environ.setdefault("RAY_DEDUP_LOGS", "0")
torch.set_num_threads(1)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def random_weights(obs_dim, n_actions, hidden=(64, 64), seed=0):
    from rrt_ray.learner import QNetwork

    torch.manual_seed(seed)
    return QNetwork(obs_dim, n_actions, list(hidden)).get_weights()


def cli_main(*argv) -> int:
    """`rrt-ray ARGV` in this process: its exit code; the SIGTERM handler main() installs is taken back."""
    from rrt_ray import cli

    sigterm = signal.getsignal(signal.SIGTERM)
    try:
        return cli.main([str(a) for a in argv])
    except SystemExit as exit_:
        return exit_.code
    finally:
        signal.signal(signal.SIGTERM, sigterm)


# The longest files first (the last `--durations` run, docs/testing.md). `make test`'s two workers take whole files
# in collection order (`--no-loadscope-reorder`; xdist would otherwise send the files with the most tests first), so
# a long file collected last would run alone at the end while the other worker idles.
LONGEST_FILES = ("test_sweep_faults.py", "test_plugin_env.py", "test_job_submit.py", "test_sweep.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FILES)))  # stable: order within a file kept
