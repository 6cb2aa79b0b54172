# Ray cluster launcher config for machines you already have (provider type `local`).
# See cluster/README.md.
#
#   ray up cluster/onprem.yaml         # run from the repository root: file_mounts uses "."
#   ray dashboard cluster/onprem.yaml  # SSH port-forward; leave running
#   RAY_ADDRESS=http://127.0.0.1:8265 bash cluster/submit.sh
#   ray down cluster/onprem.yaml
#
# The IPs below are documentation placeholders (RFC 5737 TEST-NET-2): replace them.
# Each machine needs SSH access for auth.ssh_user (key-based, passwordless sudo not
# required), Python 3.10+ with the venv module, and rsync. Ray's ports must be open
# between the machines (GCS 6379, object manager 8076, and Ray's worker ports);
# nothing needs to be open to the outside except SSH.
# Checked offline by tests/integration/test_cluster_configs.py against Ray's own schema.

cluster_name: rrt-ray-onprem

# Token authentication (Ray >= 2.52): `ray up` ships this machine's token to the
# head and sets RAY_AUTH_MODE=token in every node's start commands.
auth_mode: token

provider:
  type: local
  head_ip: 198.51.100.10
  # One entry per worker machine; max_workers defaults to their number.
  worker_ips:
    - 198.51.100.11
    - 198.51.100.12

auth:
  ssh_user: ubuntu
  # The key that `ray up` (and the head, to reach the workers) uses.
  ssh_private_key: ~/.ssh/id_ed25519

# A local cluster has a single node type, filled in by Ray: no
# available_node_types / head_node_type here (the launcher rejects them).

# The repository, copied to every node.
file_mounts:
  "~/rrt-ray": "."
cluster_synced_files: []
file_mounts_sync_continuously: false
rsync_exclude:
  - ".venv"
  - ".git"
  - "results"
  - "**/__pycache__"
  - "*.egg-info"
rsync_filter:
  - ".gitignore"

initialization_commands: []

# Run on every node, in a login shell that sources ~/.bashrc. Idempotent.
setup_commands:
  - test -x ~/rrt-venv/bin/python || python3 -m venv ~/rrt-venv
  - grep -q rrt-venv ~/.bashrc || echo 'export PATH="$HOME/rrt-venv/bin:$PATH"' >> ~/.bashrc
  - ~/rrt-venv/bin/python -m pip install -q --upgrade pip
  # torch first, the CPU build from PyTorch's CPU index: a bare torch requirement
  # would pull the multi-GB CUDA build from PyPI.
  - ~/rrt-venv/bin/python -m pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
  - ~/rrt-venv/bin/python -m pip install -q ~/rrt-ray

head_setup_commands: []
worker_setup_commands: []

# `ray stop` here runs on the cluster's own machines, to restart Ray after an update:
# it stops every Ray process on that machine, so use machines dedicated to this.
# The dashboard (and the job server in it) binds to 127.0.0.1 only.
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -c unlimited;
    ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1 --dashboard-port=8265
    --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
    --disable-usage-stats
