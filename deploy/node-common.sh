# shellcheck shell=bash
# Shared by start-head.sh and start-worker.sh: settings, token setup and the
# `ray start` launch. Sourced, never run. Every setting is an environment
# variable with a default; the flags the scripts accept only set these variables.

# --- settings (environment variable, default) -----------------------------------
ds_defaults() {
    # Unset: 127.0.0.1. Set but empty: no --node-ip-address, Ray picks the address
    # (start-worker.sh's default: the interface that routes to the head).
    NODE_IP="${NODE_IP-127.0.0.1}"
    OBJECT_MANAGER_PORT="${OBJECT_MANAGER_PORT:-8076}"
    NODE_MANAGER_PORT="${NODE_MANAGER_PORT:-8077}"
    MIN_WORKER_PORT="${MIN_WORKER_PORT:-10002}"
    MAX_WORKER_PORT="${MAX_WORKER_PORT:-10999}"
    # Pinned so a firewall rule can name them; empty lets Ray pick a free port.
    DASHBOARD_AGENT_LISTEN_PORT="${DASHBOARD_AGENT_LISTEN_PORT-52365}"
    DASHBOARD_AGENT_GRPC_PORT="${DASHBOARD_AGENT_GRPC_PORT-52366}"
    RUNTIME_ENV_AGENT_PORT="${RUNTIME_ENV_AGENT_PORT-52367}"
    METRICS_EXPORT_PORT="${METRICS_EXPORT_PORT-52368}"
    NUM_CPUS="${NUM_CPUS:-}"
    NUM_GPUS="${NUM_GPUS:-}"
    # Ray's own convention: its temp dir is $RAY_TMPDIR/ray (default /tmp/ray).
    TEMP_DIR="${TEMP_DIR:-${RAY_TMPDIR:-/tmp}/ray}"
    BLOCK="${BLOCK:-0}"
    RAY_BIN="${RAY_BIN:-ray}"
    export RAY_AUTH_MODE="${RAY_AUTH_MODE:-token}"
    # Headless rendering in every actor: the raylet passes its environment on to
    # the workers it starts. EGL first; MUJOCO_GL=osmesa is the software fallback
    # for hosts without an EGL driver (slower, needs libosmesa6).
    export MUJOCO_GL="${MUJOCO_GL:-egl}"
    export PYOPENGL_PLATFORM="${PYOPENGL_PLATFORM:-$MUJOCO_GL}"
    # llvmpipe (Mesa's software rasterizer) otherwise starts one thread per core
    # in every actor process and they fight over the CPUs Ray assigned.
    export LP_NUM_THREADS="${LP_NUM_THREADS:-1}"
}

ds_common_help() {
    cat <<'EOF'
Settings shared by head and worker (environment variable, default):
  NODE_IP                    --node-ip-address; head default 127.0.0.1, which Ray
                             on Linux replaces with this host's primary IP; worker
                             default empty: the interface that routes to the head.
                             On a real cluster set the private interface IP.
  OBJECT_MANAGER_PORT=8076   NODE_MANAGER_PORT=8077
  MIN_WORKER_PORT=10002      MAX_WORKER_PORT=10999  (one port per worker process)
  DASHBOARD_AGENT_LISTEN_PORT=52365   DASHBOARD_AGENT_GRPC_PORT=52366
  RUNTIME_ENV_AGENT_PORT=52367        METRICS_EXPORT_PORT=52368
                             (set one to the empty string to let Ray pick)
  NUM_CPUS, NUM_GPUS         unset: Ray detects them        (--num-cpus, --num-gpus)
  RAY_TMPDIR=/tmp            TEMP_DIR=$RAY_TMPDIR/ray        (--temp-dir DIR)
                             keep TEMP_DIR short: Ray's unix socket paths live in it
  BLOCK=0                    1: run `ray start --block` in the foreground (--block)
  RAY_BIN=ray                the ray executable
  RAY_AUTH_MODE=token        token authentication; `disabled` only on a trusted box
  RAY_AUTH_TOKEN             the token itself (highest precedence), or
  RAY_AUTH_TOKEN_PATH        a file holding it, else ~/.ray/auth_token
  MUJOCO_GL=egl              headless GL for the actors (osmesa: software fallback)
  LP_NUM_THREADS=1           Mesa llvmpipe threads per process

Arguments after `--` go to `ray start` unchanged. Stop the node with
  deploy/stop-node.sh TEMP_DIR
which ends only the processes this script started (unlike `ray stop`, which
ends every Ray process of the user on this machine).
EOF
}

ds_die() {
    echo "error: $*" >&2
    exit 2
}

ds_check_port() { # name value
    local name="$1" value="$2"
    [[ -z "$value" ]] && return 0
    if ! [[ "$value" =~ ^[0-9]+$ ]] || ((value < 1 || value > 65535)); then
        ds_die "$name=$value is not a TCP port (1..65535)"
    fi
}

ds_validate() {
    local var
    for var in OBJECT_MANAGER_PORT NODE_MANAGER_PORT MIN_WORKER_PORT MAX_WORKER_PORT \
        DASHBOARD_AGENT_LISTEN_PORT DASHBOARD_AGENT_GRPC_PORT RUNTIME_ENV_AGENT_PORT \
        METRICS_EXPORT_PORT "$@"; do
        ds_check_port "$var" "${!var}"
    done
    if ((MIN_WORKER_PORT > MAX_WORKER_PORT)); then
        ds_die "MIN_WORKER_PORT=$MIN_WORKER_PORT is above MAX_WORKER_PORT=$MAX_WORKER_PORT"
    fi
    for var in NUM_CPUS NUM_GPUS; do
        if [[ -n "${!var}" && ! "${!var}" =~ ^[0-9]+$ ]]; then
            ds_die "$var=${!var} is not a whole number; leave it unset to let Ray detect it"
        fi
    done
    case "$RAY_AUTH_MODE" in
        token) ;;
        disabled) echo "warning: RAY_AUTH_MODE=disabled: anyone who reaches the GCS or" \
            "dashboard port can run code on this node" >&2 ;;
        *) ds_die "RAY_AUTH_MODE=$RAY_AUTH_MODE; use token (default) or disabled" ;;
    esac
    case "$MUJOCO_GL" in
        egl | osmesa | glfw) ;;
        *) ds_die "MUJOCO_GL=$MUJOCO_GL; use egl (default) or osmesa (software fallback)" ;;
    esac
    # Ray puts unix sockets under TEMP_DIR/session_<date>_<pid>/sockets/; the
    # kernel limits a socket path to 107 bytes.
    if ((${#TEMP_DIR} > 48)); then
        ds_die "TEMP_DIR=$TEMP_DIR is ${#TEMP_DIR} characters; keep it to 48 or fewer" \
            "(Ray's socket paths inside it must fit in 107 bytes)"
    fi
    command -v "$RAY_BIN" >/dev/null || ds_die "RAY_BIN=$RAY_BIN not found; activate the venv" \
        "that has ray installed (pip install .)"
}

# Token authentication exists from Ray 2.52 on; an older Ray ignores RAY_AUTH_MODE and
# would start a cluster anyone on the network can submit jobs to.
DS_MIN_RAY_FOR_TOKEN="2.52"
ds_check_ray_version() {
    [[ $RAY_AUTH_MODE == token ]] || return 0
    local version
    version=$("$RAY_BIN" --version 2>/dev/null | grep -oE '[0-9]+\.[0-9]+(\.[0-9]+)?' | head -n1)
    [[ -n $version ]] || ds_die "could not read the Ray version from '$RAY_BIN --version'"
    local lowest
    lowest=$(printf '%s\n%s\n' "$DS_MIN_RAY_FOR_TOKEN" "$version" | sort -V | head -n1)
    if [[ $lowest != "$DS_MIN_RAY_FOR_TOKEN" ]]; then
        ds_die "Ray $version has no token authentication (RAY_AUTH_MODE=token needs" \
            ">= $DS_MIN_RAY_FOR_TOKEN); pip install 'ray[default]>=$DS_MIN_RAY_FOR_TOKEN'," \
            "or set RAY_AUTH_MODE=disabled on a trusted, isolated machine"
    fi
}

# Parse the flags both scripts share. Sets EXTRA_ARGS to what follows `--`; a
# flag only one script takes goes to that script's ds_parse_role_arg, which sets
# DS_SHIFT to the number of words it used.
# shellcheck disable=SC2034  # EXTRA_ARGS is read by the sourcing script
ds_parse_args() {
    EXTRA_ARGS=()
    while (($#)); do
        case "$1" in
            -h | --help) usage; exit 0 ;;
            --node-ip-address) NODE_IP="${2:?--node-ip-address needs a value}"; shift ;;
            --num-cpus) NUM_CPUS="${2:?--num-cpus needs a value}"; shift ;;
            --num-gpus) NUM_GPUS="${2:?--num-gpus needs a value}"; shift ;;
            --temp-dir) TEMP_DIR="${2:?--temp-dir needs a value}"; shift ;;
            --block) BLOCK=1 ;;
            --) shift; EXTRA_ARGS=("$@"); break ;;
            *) if ! ds_parse_role_arg "$@"; then
                   ds_die "unknown argument '$1'; see --help"
               fi
               shift "$DS_SHIFT"; continue ;;
        esac
        shift
    done
}

# Make sure this node has the cluster's token. The head may create one; a worker
# must be given the head's (a token made on a worker cannot match).
ds_setup_token() { # role: head|worker
    local role="$1" path
    [[ "$RAY_AUTH_MODE" == token ]] || return 0
    if [[ -n "${RAY_AUTH_TOKEN:-}" ]]; then
        return 0
    fi
    path="${RAY_AUTH_TOKEN_PATH:-$HOME/.ray/auth_token}"
    if [[ ! -s "$path" ]]; then
        if [[ "$role" != head ]]; then
            ds_die "token auth is on but $path is missing or empty. Copy the head's token" \
                "(run \`ray get-auth-token\` there) into it, or set RAY_AUTH_TOKEN."
        fi
        # 32 random bytes as hex, the same shape as `ray get-auth-token --generate`.
        (umask 077 && mkdir -p "$(dirname "$path")" &&
            head -c 32 /dev/urandom | od -An -tx1 | tr -d ' \n' >"$path")
        echo "generated a new auth token in $path; copy it to every worker and client" >&2
    fi
    local mode
    mode="$(stat -c %a "$path" 2>/dev/null || echo 600)"
    if (((8#$mode & 8#077) != 0)); then
        echo "warning: $path has mode $mode, other users can read it; run chmod 600 $path" >&2
    fi
}

# Port and resource flags both node kinds take.
ds_node_args() {
    NODE_ARGS=(
        --object-manager-port "$OBJECT_MANAGER_PORT"
        --node-manager-port "$NODE_MANAGER_PORT"
        --min-worker-port "$MIN_WORKER_PORT"
        --max-worker-port "$MAX_WORKER_PORT"
        --temp-dir "$TEMP_DIR"
        --disable-usage-stats
    )
    [[ -n "$NODE_IP" ]] && NODE_ARGS+=(--node-ip-address "$NODE_IP")
    [[ -n "$DASHBOARD_AGENT_LISTEN_PORT" ]] &&
        NODE_ARGS+=(--dashboard-agent-listen-port "$DASHBOARD_AGENT_LISTEN_PORT")
    [[ -n "$DASHBOARD_AGENT_GRPC_PORT" ]] &&
        NODE_ARGS+=(--dashboard-agent-grpc-port "$DASHBOARD_AGENT_GRPC_PORT")
    [[ -n "$RUNTIME_ENV_AGENT_PORT" ]] &&
        NODE_ARGS+=(--runtime-env-agent-port "$RUNTIME_ENV_AGENT_PORT")
    [[ -n "$METRICS_EXPORT_PORT" ]] && NODE_ARGS+=(--metrics-export-port "$METRICS_EXPORT_PORT")
    [[ -n "$NUM_CPUS" ]] && NODE_ARGS+=(--num-cpus "$NUM_CPUS")
    [[ -n "$NUM_GPUS" ]] && NODE_ARGS+=(--num-gpus "$NUM_GPUS")
    return 0
}

# Run `ray start` under setsid (a new POSIX session) so every process it leaves behind shares one
# process group, recorded in TEMP_DIR/depthswarm-node.pgid for stop-node.sh.
ds_launch() { # ray start arguments...
    ds_check_ray_version
    mkdir -p "$TEMP_DIR"
    if [[ "$BLOCK" == 1 ]]; then
        exec "$RAY_BIN" start "$@" --block
    fi
    local pgid_file="$TEMP_DIR/depthswarm-node.pgid"
    if command -v setsid >/dev/null; then
        # shellcheck disable=SC2016  # $$ expands in the inner shell, on purpose
        setsid --wait bash -c 'echo "$$" >"$1"; shift; exec "$@"' _ \
            "$pgid_file" "$RAY_BIN" start "$@"
        echo "node processes: process group $(cat "$pgid_file");" \
            "stop with deploy/stop-node.sh $TEMP_DIR" >&2
    else
        echo "warning: setsid not found; stop this node with \`ray stop\`" >&2
        "$RAY_BIN" start "$@"
    fi
}
