#!/usr/bin/env bash
# One-shot set-up on a fresh machine: system library for open3d, .venv, torch (CPU), the project (editable, dev extra).
# Idempotent: re-running installs only what is missing. Used by `make setup` (and so by `make demo` / `make test`).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
SUDO=""
if [[ $(id -u) -ne 0 ]] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi

# open3d needs libusb-1.0 at import time
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "[setup] installing libusb-1.0-0 (needed by open3d)"
  $SUDO apt-get update -qq || true
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

if [[ ! -x .venv/bin/python ]]; then
  echo "[setup] creating .venv"
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi

# torch first, pinned: on this machine pip takes the CPU build from local disk; unpinned would pull CUDA (GBs)
if ! .venv/bin/python -c 'import torch' >/dev/null 2>&1; then
  echo "[setup] installing torch==2.13.0 (CPU)"
  .venv/bin/python -m pip install -q torch==2.13.0 || \
    .venv/bin/python -m pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
fi

echo "[setup] installing iglnav_geo (editable, dev extra)"
.venv/bin/python -m pip install -q -e '.[dev]'
.venv/bin/python -c 'import open3d, gtsam, pycolmap, kiss_icp, skfmm, cv2, torch' 
echo "[setup] done"
