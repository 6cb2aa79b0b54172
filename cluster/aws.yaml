# Ray cluster launcher config for AWS (see cluster/README.md).
#
#   ray up cluster/aws.yaml            # run from the repository root: file_mounts uses "."
#   ray dashboard cluster/aws.yaml     # SSH port-forward; leave running
#   RAY_ADDRESS=http://127.0.0.1:8265 bash cluster/submit.sh
#   ray down cluster/aws.yaml
#
# Needs AWS credentials (boto3) on the machine that runs `ray up`, not on this file.
# Checked offline by tests/integration/test_cluster_configs.py against Ray's own schema.

cluster_name: rrt-ray

# Workers launched in addition to the head node, all node types together.
max_workers: 4
upscaling_speed: 1.0
idle_timeout_minutes: 10

# Token authentication (Ray >= 2.52). `ray up` ships this machine's token
# (RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token; it creates
# ~/.ray/auth_token if none exists) to the head at ~/.ray/auth_token and sets
# RAY_AUTH_MODE=token in every node's start commands.
auth_mode: token

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  # Terminate idle nodes instead of stopping them (stopped nodes keep costing EBS).
  cache_stopped_nodes: false
  # No security_group here: Ray creates one that admits SSH (22) from anywhere and
  # all traffic between the cluster's own nodes, nothing else. The dashboard and
  # job server stay unreachable from outside; use `ray dashboard` (SSH tunnel).

auth:
  ssh_user: ubuntu
  # ssh_private_key: ~/.ssh/my-key.pem   # then also set KeyName in each node_config

available_node_types:
  ray.head.default:
    # The head runs the driver of each sweep and Tune's controller; give it no
    # trial work (CPU: 0) so trials land on the workers. Remove to let it share.
    resources: {"CPU": 0}
    node_config:
      InstanceType: m5.xlarge
      # Ray's built-in default AMI (an old Deep Learning AMI) is too old for Ray 2.61:
      # put an Ubuntu 22.04 or 24.04 x86_64 AMI of your region here.
      ImageId: ami-REPLACE-WITH-UBUNTU-AMI
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
  ray.worker.cpu:
    min_workers: 0
    max_workers: 4
    # CPU count is detected from the instance type (c5.2xlarge: 8 vCPUs).
    resources: {}
    node_config:
      InstanceType: c5.2xlarge
      ImageId: ami-REPLACE-WITH-UBUNTU-AMI
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100

head_node_type: ray.head.default

# The repository, copied to every node (run `ray up` from the repository root).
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

# Run on every node, in a login shell that sources ~/.bashrc. Idempotent, so
# `ray up` can be rerun to push new code.
setup_commands:
  - sudo apt-get update -y && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y python3-venv python3-pip rsync
  - test -x ~/rrt-venv/bin/python || python3 -m venv ~/rrt-venv
  - grep -q rrt-venv ~/.bashrc || echo 'export PATH="$HOME/rrt-venv/bin:$PATH"' >> ~/.bashrc
  - ~/rrt-venv/bin/python -m pip install -q --upgrade pip
  # torch first, the CPU build from PyTorch's CPU index: a bare torch requirement
  # would pull the multi-GB CUDA build from PyPI.
  - ~/rrt-venv/bin/python -m pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
  # Then the package (ray[default,rllib,tune]==2.61.*, gymnasium, ... come with it).
  - ~/rrt-venv/bin/python -m pip install -q ~/rrt-ray

head_setup_commands:
  # The autoscaler on the head launches workers through boto3.
  - ~/rrt-venv/bin/python -m pip install -q "boto3>=1.4.8"

worker_setup_commands: []

# `ray stop` here runs on the cluster's own nodes, to restart Ray after an update.
# The dashboard (and the job server in it) binds to 127.0.0.1 only.
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1 --dashboard-port=8265
    --disable-usage-stats

worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
    --disable-usage-stats
