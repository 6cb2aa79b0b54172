# Ray runtime environment for `ray job submit` (see cluster/submit.sh and cluster/README.md).
#
#   ray job submit --address http://127.0.0.1:8265 --working-dir . \
#       --runtime-env cluster/runtime_env.yaml -- rrt-ray sweep configs/sweeps/quick_k.yaml
#
# working_dir is given on the command line (--working-dir overrides any working_dir here).
# Ray zips it (at most 100 MiB after excludes), uploads it to the cluster, unpacks it on
# every node that runs a task of this job, and makes it the job's cwd and the first entry
# of its PYTHONPATH.

# Keep the upload small: gitignore-style patterns, relative to working_dir.
excludes:
  - .venv
  - .git
  - results
  - "**/__pycache__"
  - .pytest_cache
  - "*.egg-info"
  - build

# Install the uploaded copy of the package into a virtualenv for this job. Ray clones
# the cluster's own Python environment (ray, torch and the other dependencies that the
# launcher's setup_commands or the container image put there), then runs pip in it.
# The working_dir is unpacked before pip runs and its path is in
# RAY_RUNTIME_ENV_CREATE_WORKING_DIR, which pip expands in its requirements file. The
# entrypoint then runs with that virtualenv activated, so the `rrt-ray` console script
# is on PATH.
pip:
  packages:
    - ${RAY_RUNTIME_ENV_CREATE_WORKING_DIR}
  pip_check: false
  pip_install_options:
    - --disable-pip-version-check
    - --no-cache-dir
    # Build with the setuptools already in the environment instead of downloading
    # one: with every dependency already installed, pip then needs no index at all.
    - --no-build-isolation
    # Only consulted if a dependency is missing: then torch comes as the CPU build,
    # not the multi-GB CUDA build that plain PyPI serves for Linux x86_64.
    - --extra-index-url
    - https://download.pytorch.org/whl/cpu

env_vars:
  # Show every actor's and task's log line, not one line per repeated message.
  RAY_DEDUP_LOGS: "0"
  PYTHONUNBUFFERED: "1"
