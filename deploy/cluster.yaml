# Ray autoscaler config for depthswarm on AWS: `ray up deploy/cluster.yaml`, run
# from the repository root (file_mounts and rsync paths are relative to it).
#
# Before the first `ray up`:
#   * pick an Ubuntu 24.04 (Python 3.12) AMI for your region and put it in ImageId;
#   * have a token on this machine: `ray get-auth-token --generate` writes
#     ~/.ray/auth_token. With `auth_mode: token` (Ray 2.61), `ray up` copies that
#     token (or RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH) to ~/.ray/auth_token on the
#     head, and the head passes it to every worker it launches.
# Then: `ray dashboard deploy/cluster.yaml` tunnels the loopback-only dashboard
# to http://127.0.0.1:8265, and deploy/submit.sh submits a training job through it.
cluster_name: depthswarm

# Ray sets RAY_AUTH_MODE to this in every node's start commands and ships the
# token (see above). The start commands below also export it, so they stay
# token-protected when copied elsewhere.
auth_mode: token

max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  # false: `ray up` (run from your laptop) reaches every node, head and
  # workers alike, over its public IP, so every node gets one (in a default
  # VPC subnet). The security group Ray creates admits SSH from anywhere and
  # everything else only from the cluster's own nodes; Ray's traffic between
  # nodes uses their private IPs. For nodes with no public IP, run `ray up`
  # from a machine inside the VPC with use_internal_ips: true and subnets
  # without public IPs (SubnetIds in node_config).
  use_internal_ips: false
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  # Head: GCS, dashboard, the learner (the job's driver). No rollout actors.
  head:
    resources: {"CPU": 0}
    node_config:
      InstanceType: m6i.2xlarge
      ImageId: ami-0123456789abcdef0  # Ubuntu 24.04 LTS amd64: replace for your region
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 100
            VolumeType: gp3
  # Rollout workers: MuJoCo envs rendering depth through Mesa EGL on the CPU.
  rollout_cpu:
    min_workers: 1
    max_workers: 8
    resources: {}
    node_config:
      InstanceType: c6i.4xlarge
      ImageId: ami-0123456789abcdef0  # same AMI as the head
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs:
            VolumeSize: 60
            VolumeType: gp3

head_node_type: head

# The project, from the directory `ray up` runs in (the repository root).
file_mounts:
  "~/depthswarm": "."
rsync_exclude:
  - ".venv"
  - ".git"
  - "runs"
  - "**/__pycache__"
rsync_filter:
  - ".gitignore"

initialization_commands: []

# Run on every node, head and workers, in this order.
setup_commands:
  # Headless GL: Mesa EGL (default MUJOCO_GL=egl) and OSMesa (the software
  # fallback, MUJOCO_GL=osmesa).
  - >-
    sudo apt-get update -q &&
    sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends
    libegl1 libegl-mesa0 libgl1-mesa-dri libglvnd0 libosmesa6 python3-venv
  # Ubuntu 24.04's system Python is externally managed: use a venv, and put it
  # on PATH for the autoscaler's login shells.
  - test -x ~/venv/bin/python || python3 -m venv ~/venv
  - grep -q 'venv/bin/activate' ~/.bashrc || echo 'source ~/venv/bin/activate' >> ~/.bashrc
  # The CPU wheel of torch first, so `pip install` of the project keeps it and
  # does not pull the CUDA build.
  - ~/venv/bin/pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0
  # The Ray pyproject.toml pins: the autoscaler on the head, this file's
  # auth_mode (2.61) and every driver must agree.
  - ~/venv/bin/pip install "ray[default]==2.61.0"
  - ~/venv/bin/pip install ~/depthswarm

head_setup_commands:
  # The AWS node provider of the autoscaler needs boto3 on the head.
  - ~/venv/bin/pip install boto3

worker_setup_commands: []

# deploy/start-*.sh hold the ports, the dashboard binding and the GL settings.
# NODE_IP keeps its defaults: on the head 127.0.0.1, which Ray replaces with the
# private IP; on a worker empty, so Ray takes the interface that routes to the head.
head_start_ray_commands:
  - ray stop
  - >-
    export RAY_AUTH_MODE=token MUJOCO_GL=egl LP_NUM_THREADS=1 DASHBOARD_HOST=127.0.0.1;
    ulimit -n 65536;
    ~/depthswarm/deploy/start-head.sh --port 6379
    -- --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - >-
    export RAY_AUTH_MODE=token MUJOCO_GL=egl LP_NUM_THREADS=1;
    ulimit -n 65536;
    HEAD_ADDRESS=$RAY_HEAD_IP:6379 ~/depthswarm/deploy/start-worker.sh
