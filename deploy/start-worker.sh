#!/usr/bin/env bash
# Join this machine to a depthswarm Ray cluster as a worker node (rollout actors).
set -euo pipefail

DEPLOY_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=node-common.sh
source "$DEPLOY_DIR/node-common.sh"

usage() {
    cat <<'EOF'
Usage: HEAD_ADDRESS=HOST:PORT deploy/start-worker.sh [FLAGS] [-- EXTRA RAY START ARGS]

Starts `ray start --address HEAD_ADDRESS` for depthswarm. The head's auth token
must already be here: in RAY_AUTH_TOKEN, in the file RAY_AUTH_TOKEN_PATH names,
or in ~/.ray/auth_token (copy it from the head: `ray get-auth-token` there).

Flags (each sets the variable named in brackets):
  --address HOST:PORT [HEAD_ADDRESS]  --node-ip-address IP [NODE_IP]
  --num-cpus N [NUM_CPUS]             --num-gpus N [NUM_GPUS]
  --temp-dir DIR [TEMP_DIR]           --block [BLOCK=1]
  -h, --help                          show this help

Worker settings (environment variable, default):
  HEAD_ADDRESS               required: the head's NODE_IP:GCS_PORT, e.g. 10.0.0.5:6379

EOF
    ds_common_help
}

# shellcheck disable=SC2034  # DS_SHIFT is read by ds_parse_args
ds_parse_role_arg() {
    DS_SHIFT=2
    case "$1" in
        --address) HEAD_ADDRESS="${2:?--address needs a value}" ;;
        *) return 1 ;;
    esac
}

ds_parse_args "$@"
NODE_IP="${NODE_IP-}" # empty: Ray takes the address that routes to HEAD_ADDRESS
ds_defaults
HEAD_ADDRESS="${HEAD_ADDRESS:-}"
[[ -n "$HEAD_ADDRESS" ]] || ds_die "HEAD_ADDRESS is not set; give the head's HOST:PORT" \
    "(e.g. HEAD_ADDRESS=10.0.0.5:6379) or --address HOST:PORT"
[[ "$HEAD_ADDRESS" =~ ^[^:]+:[0-9]+$ ]] || ds_die "HEAD_ADDRESS=$HEAD_ADDRESS is not HOST:PORT"
# shellcheck disable=SC2034  # read through ${!name} in ds_validate
HEAD_PORT="${HEAD_ADDRESS##*:}"
ds_validate HEAD_PORT # validated by name, through ${!name}
ds_setup_token worker
ds_node_args

ds_launch --address "$HEAD_ADDRESS" "${NODE_ARGS[@]}" "${EXTRA_ARGS[@]}"
