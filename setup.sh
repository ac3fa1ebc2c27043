#!/usr/bin/env bash
# One-time (idempotent) setup of a fresh Debian/Ubuntu machine: headless GL system packages,
# a Python 3.11 virtual environment in .venv, CPU PyTorch, and this project with its test extra.
#
#   bash setup.sh            # then .venv/bin/python -m learner.main --actors 2
#
# Environment: PYTHON (default python3.11, else python3), TORCH_SPEC (default torch==2.13.0),
# TORCH_INDEX_URL (e.g. https://download.pytorch.org/whl/cpu for the small CPU wheel).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"

gl_packages=(libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6)
missing=()
if command -v dpkg >/dev/null 2>&1; then
  for p in "${gl_packages[@]}"; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
  done
fi
if ((${#missing[@]})); then
  echo "setup.sh: installing headless GL packages: ${missing[*]}"
  sudo_cmd=""
  [[ $(id -u) -ne 0 ]] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}"
fi

PYTHON=${PYTHON:-$(command -v python3.11 || command -v python3)}
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "setup.sh: need Python >= 3.11, $PYTHON is $("$PYTHON" --version 2>&1)" >&2
  exit 1
fi
[[ -x .venv/bin/python ]] || "$PYTHON" -m venv .venv
py=.venv/bin/python
$py -m pip install -q --upgrade pip
# Torch first, pinned, so the range in pyproject.toml is already satisfied (a bare range
# would pull a multi-GB CUDA build on a CPU-only machine).
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
if ! $py -c 'import torch' >/dev/null 2>&1; then
  if [[ -n ${TORCH_INDEX_URL:-} ]]; then
    $py -m pip install -q "$TORCH_SPEC" --index-url "$TORCH_INDEX_URL"
  else
    $py -m pip install -q "$TORCH_SPEC"
  fi
fi
$py -m pip install -q -e ".[test]"
echo "setup.sh: ready ($($py -c 'import torch, ray, mujoco; print("torch", torch.__version__, "ray", ray.__version__, "mujoco", mujoco.__version__)'))"
