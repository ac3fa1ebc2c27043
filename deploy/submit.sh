#!/usr/bin/env bash
# Submit a depthswarm training run to a Ray cluster through the Jobs API.
set -euo pipefail

REPO_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

usage() {
    cat <<'EOF'
Usage: deploy/submit.sh [--dry-run] [--no-wait] [-- LEARNER ARGS]

Runs `ray job submit` with this repository as the working_dir and the entrypoint
  python -m learner.main --address auto --actors $ACTORS LEARNER ARGS
e.g.  ACTORS=8 deploy/submit.sh -- --total-steps 2000000 --config configs/x.toml

Settings (environment variable, default):
  DASHBOARD_ADDRESS=http://127.0.0.1:8265  the head's dashboard / Jobs API. It
                      binds to loopback: from elsewhere, tunnel it first
                      (`ray dashboard deploy/cluster.yaml`, `ssh -L 8265:127.0.0.1:8265
                      HEAD`, or `kubectl port-forward svc/<cluster>-head-svc 8265`)
  ACTORS=2            rollout actors
  RAY_AUTH_MODE=token the CLI then sends `Authorization: Bearer <token>`, the token
                      taken from RAY_AUTH_TOKEN, else the file RAY_AUTH_TOKEN_PATH,
                      else ~/.ray/auth_token: the head's token (`ray get-auth-token`
                      on the head prints it)
  MUJOCO_GL=egl       passed to the job's runtime env (osmesa: software fallback)
  SUBMISSION_ID       optional job id (ray picks one if unset)
  ENTRYPOINT          replaces the whole entrypoint (smoke tests), e.g.
                      ENTRYPOINT='python -c "print(1)"'
  RAY_BIN=ray         the ray executable

Flags: --dry-run prints the command and exits; --no-wait returns after submitting.
EOF
}

DRY_RUN=0
WAIT_ARGS=()
LEARNER_ARGS=()
while (($#)); do
    case "$1" in
        -h | --help) usage; exit 0 ;;
        --dry-run) DRY_RUN=1 ;;
        --no-wait) WAIT_ARGS=(--no-wait) ;;
        --) shift; LEARNER_ARGS=("$@"); break ;;
        *) echo "error: unknown argument '$1'; learner arguments go after --" >&2; exit 2 ;;
    esac
    shift
done

DASHBOARD_ADDRESS="${DASHBOARD_ADDRESS:-http://127.0.0.1:8265}"
ACTORS="${ACTORS:-2}"
RAY_BIN="${RAY_BIN:-ray}"
export RAY_AUTH_MODE="${RAY_AUTH_MODE:-token}"
MUJOCO_GL="${MUJOCO_GL:-egl}"

[[ "$ACTORS" =~ ^[1-9][0-9]*$ ]] || { echo "error: ACTORS=$ACTORS; give a positive" \
    "whole number of rollout actors" >&2; exit 2; }
[[ "$DASHBOARD_ADDRESS" =~ ^https?:// ]] || { echo "error: DASHBOARD_ADDRESS=" \
    "$DASHBOARD_ADDRESS must be an http(s):// URL of the dashboard, not the GCS address" >&2
    exit 2; }

if [[ -n "${ENTRYPOINT:-}" ]]; then
    # ENTRYPOINT is a shell command line: split it as a shell would (quotes
    # kept, nothing expanded here); `ray job submit` quotes the words back.
    mapfile -t ENTRY < <(python3 -c 'import shlex, sys; print(*shlex.split(sys.argv[1]), sep="\n")' \
        "$ENTRYPOINT")
else
    ENTRY=(python -m learner.main --address auto --actors "$ACTORS" "${LEARNER_ARGS[@]}")
fi

# Env for every process of the job (driver and actors); the nodes export the
# same, this keeps a job right on a cluster started without deploy/start-*.sh.
# Excluded from the upload: git, venvs, caches and run output (runs/, any
# checkpoints/ directory). The shipped policies/*.pt go with it, so
# `-- --init-from policies/default.pt` finds its policy on the cluster.
EXCLUDES='[".git", ".venv", "**/.venv", "runs", "**/checkpoints", "**/__pycache__", ".pytest_cache", ".ruff_cache", ".hypothesis"]'
RUNTIME_ENV=$(printf '{"env_vars": {"MUJOCO_GL": "%s", "PYOPENGL_PLATFORM": "%s", %s}, "excludes": %s}' \
    "$MUJOCO_GL" "$MUJOCO_GL" '"LP_NUM_THREADS": "1"' "$EXCLUDES")

CMD=("$RAY_BIN" job submit
    --address "$DASHBOARD_ADDRESS"
    --working-dir "$REPO_DIR"
    --runtime-env-json "$RUNTIME_ENV"
    "${WAIT_ARGS[@]}")
[[ -n "${SUBMISSION_ID:-}" ]] && CMD+=(--submission-id "$SUBMISSION_ID")
CMD+=(-- "${ENTRY[@]}")

if [[ "$DRY_RUN" == 1 ]]; then
    printf 'RAY_AUTH_MODE=%s' "$RAY_AUTH_MODE"
    printf ' %q' "${CMD[@]}"
    printf '\n'
    exit 0
fi
if [[ "$RAY_AUTH_MODE" == token && -z "${RAY_AUTH_TOKEN:-}" &&
    ! -s "${RAY_AUTH_TOKEN_PATH:-$HOME/.ray/auth_token}" ]]; then
    echo "error: token auth is on but no token here: set RAY_AUTH_TOKEN, or put the" \
        "head's token (\`ray get-auth-token\` there) in ${RAY_AUTH_TOKEN_PATH:-~/.ray/auth_token}" >&2
    exit 2
fi
exec "${CMD[@]}"
