#!/usr/bin/env bash
# Start the Ray head node of a depthswarm cluster: token auth on, dashboard on
# loopback, fixed ports, headless GL for the rollout actors.
set -euo pipefail

DEPLOY_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=node-common.sh
source "$DEPLOY_DIR/node-common.sh"

usage() {
    cat <<'EOF'
Usage: deploy/start-head.sh [FLAGS] [-- EXTRA RAY START ARGS]

Starts `ray start --head` for depthswarm. Then, on this machine:
  python -m learner.main --address auto --actors N
or from elsewhere on the private network: --address NODE_IP:GCS_PORT.

Flags (each sets the variable named in brackets):
  --node-ip-address IP [NODE_IP]    --port N [GCS_PORT]
  --num-cpus N [NUM_CPUS]           --num-gpus N [NUM_GPUS]
  --dashboard-host H [DASHBOARD_HOST]  --dashboard-port N [DASHBOARD_PORT]
  --temp-dir DIR [TEMP_DIR]         --block [BLOCK=1]
  -h, --help                        show this help

Head settings (environment variable, default):
  GCS_PORT=6379              the address workers and drivers join: NODE_IP:GCS_PORT
  DASHBOARD_HOST=127.0.0.1   dashboard and Jobs API bind here; reach it with an SSH
                             tunnel, or set a private IP (never 0.0.0.0 on a public host)
  DASHBOARD_PORT=8265        INCLUDE_DASHBOARD=true
  RAY_CLIENT_SERVER_PORT=10001   Ray Client (ray://) server
  If token auth is on and no token exists yet, one is written to
  RAY_AUTH_TOKEN_PATH (or ~/.ray/auth_token), mode 600.

EOF
    ds_common_help
}

# shellcheck disable=SC2034  # DS_SHIFT is read by ds_parse_args
ds_parse_role_arg() {
    DS_SHIFT=2
    case "$1" in
        --port) GCS_PORT="${2:?--port needs a value}" ;;
        --dashboard-host) DASHBOARD_HOST="${2:?--dashboard-host needs a value}" ;;
        --dashboard-port) DASHBOARD_PORT="${2:?--dashboard-port needs a value}" ;;
        *) return 1 ;;
    esac
}

ds_parse_args "$@"
ds_defaults
GCS_PORT="${GCS_PORT:-6379}"
DASHBOARD_HOST="${DASHBOARD_HOST:-127.0.0.1}"
DASHBOARD_PORT="${DASHBOARD_PORT:-8265}"
INCLUDE_DASHBOARD="${INCLUDE_DASHBOARD:-true}"
RAY_CLIENT_SERVER_PORT="${RAY_CLIENT_SERVER_PORT:-10001}"
ds_validate GCS_PORT DASHBOARD_PORT RAY_CLIENT_SERVER_PORT
if [[ "$DASHBOARD_HOST" == 0.0.0.0 || "$DASHBOARD_HOST" == "::" ]]; then
    echo "warning: DASHBOARD_HOST=$DASHBOARD_HOST exposes the Jobs API (remote code" \
        "execution, token-protected) on every interface" >&2
fi
ds_setup_token head
ds_node_args

ds_launch --head \
    --port "$GCS_PORT" \
    --ray-client-server-port "$RAY_CLIENT_SERVER_PORT" \
    --include-dashboard "$INCLUDE_DASHBOARD" \
    --dashboard-host "$DASHBOARD_HOST" \
    --dashboard-port "$DASHBOARD_PORT" \
    "${NODE_ARGS[@]}" \
    "${EXTRA_ARGS[@]}"
