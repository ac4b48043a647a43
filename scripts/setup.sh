#!/usr/bin/env bash
# Set-up on a fresh machine, idempotent: the system library open3d needs, then a virtual
# environment (.venv) with the pinned CPU build of torch and this toolkit in editable mode.
set -euo pipefail
cd "$(dirname "$0")/.."

# the list read whole, then searched: `ldconfig -p | grep -q` lets grep quit at the first
# match, ldconfig die of SIGPIPE and, under pipefail, the check fail now and then
libs=$(ldconfig -p 2>/dev/null || true)
if [[ "$libs" != *libusb-1.0.so.0* ]]; then
  echo "setup: installing libusb-1.0-0 (needed by open3d)" >&2
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  log=$(mktemp)
  if ! { $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "setup: could not install libusb-1.0-0; install it by hand (apt-get install libusb-1.0-0)" >&2
    exit 1
  fi
  rm -f "$log"
fi

PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $($PYTHON --version)" >&2
  "$PYTHON" -m venv .venv
fi

stamp=.venv/.egonav-setup
want=$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: installing dependencies into .venv (a few minutes the first time)" >&2
  pip_quiet() {  # pip's output only when it fails
    local log
    log=$(mktemp)
    if ! .venv/bin/python -m pip install -q --disable-pip-version-check "$@" >"$log" 2>&1; then
      grep -v '^WARNING: Location' "$log" >&2
      rm -f "$log"
      echo "setup: pip install $* failed" >&2
      return 1
    fi
    rm -f "$log"
  }
  pip_quiet --upgrade pip
  # torch pinned to 2.13.0. Where a CPU wheel is on hand (this project's machines) pip takes
  # it; elsewhere set EGONAV_TORCH_INDEX=https://download.pytorch.org/whl/cpu for the CPU build
  # (PyPI's Linux wheels of torch are CUDA builds of several GB).
  if [ -n "${EGONAV_TORCH_INDEX:-}" ]; then
    pip_quiet --index-url "$EGONAV_TORCH_INDEX" torch==2.13.0
  else
    pip_quiet torch==2.13.0
  fi
  pip_quiet -e '.[dev]'
  .venv/bin/python -c "import torch, open3d, egonav_data" >/dev/null
  echo "$want" > "$stamp"
fi
