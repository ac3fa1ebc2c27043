#!/usr/bin/env bash
# Stop one node started by start-head.sh or start-worker.sh, and nothing else.
set -euo pipefail

usage() {
    cat <<'EOF'
Usage: deploy/stop-node.sh [TEMP_DIR]

Ends the process group recorded in TEMP_DIR/depthswarm-node.pgid by
start-head.sh / start-worker.sh: SIGTERM, then SIGKILL after STOP_TIMEOUT_S
seconds (default 20). Other Ray nodes of this user on the machine are left
alone, unlike `ray stop`. TEMP_DIR defaults to ${RAY_TMPDIR:-/tmp}/ray.
EOF
}

case "${1:-}" in
    -h | --help) usage; exit 0 ;;
esac
TEMP_DIR="${1:-${TEMP_DIR:-${RAY_TMPDIR:-/tmp}/ray}}"
STOP_TIMEOUT_S="${STOP_TIMEOUT_S:-20}"
pgid_file="$TEMP_DIR/depthswarm-node.pgid"

[[ -f "$pgid_file" ]] || { echo "error: no $pgid_file; was the node started with" \
    "deploy/start-*.sh and this TEMP_DIR?" >&2; exit 2; }
pgid="$(cat "$pgid_file")"
[[ "$pgid" =~ ^[0-9]+$ && "$pgid" -gt 1 ]] || { echo "error: $pgid_file holds '$pgid'," \
    "not a process group id" >&2; exit 2; }

# A live (not zombie) process in the group. Exited Ray processes can linger as
# zombies until init reaps them; they hold no ports and need no signal.
group_alive() {
    ps -e -o pgid=,stat= | awk -v g="$pgid" '$1 == g && $2 !~ /^Z/ { f = 1 } END { exit !f }'
}

if ! group_alive; then
    echo "process group $pgid has already exited" >&2
    rm -f "$pgid_file"
    exit 0
fi
# Guard against a recycled id: the group must hold a Ray process using TEMP_DIR.
# (Captured first: `grep -q` quitting early would fail pgrep with SIGPIPE under pipefail.)
members="$(pgrep -g "$pgid" -a || true)"
if [[ "$members" != *"$TEMP_DIR"* ]]; then
    echo "error: process group $pgid runs nothing under $TEMP_DIR; not stopping it" >&2
    exit 2
fi

kill -TERM -- "-$pgid" 2>/dev/null || true
for ((i = 0; i < STOP_TIMEOUT_S * 10; i++)); do
    group_alive || break
    sleep 0.1
done
if group_alive; then
    echo "process group $pgid still running after ${STOP_TIMEOUT_S}s; sending SIGKILL" >&2
    kill -KILL -- "-$pgid" 2>/dev/null || true
    sleep 0.5
fi
rm -f "$pgid_file"
echo "stopped process group $pgid ($TEMP_DIR)" >&2
