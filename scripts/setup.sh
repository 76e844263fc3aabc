#!/usr/bin/env bash
# One-shot set-up on a fresh machine: system library for open3d, .venv, torch (CPU), the project (editable, dev extra),
# every package at the version in constraints.txt (the versions the published figures were measured with).
# Idempotent: re-running installs only what is missing or at another version. Used by `make setup` (and so by
# `make demo` / `make test` / CI). IGLNAV_CONSTRAINTS= (empty) installs without the constraints.
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
CONSTRAINTS=${IGLNAV_CONSTRAINTS-constraints.txt}
PIN=()
if [[ -n "$CONSTRAINTS" ]]; then PIN=(-c "$CONSTRAINTS"); fi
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

# torch first, the CPU build (2.13.0+cpu: a local wheel where pip's configuration has one, else PyTorch's CPU index);
# PyPI's torch==2.13.0 (the last resort) pulls the CUDA libraries (GBs)
if ! .venv/bin/python -c 'import torch, sys; sys.exit(torch.__version__.split("+")[0] != "2.13.0")' >/dev/null 2>&1; then
  echo "[setup] installing torch==2.13.0 (CPU)"
  .venv/bin/python -m pip install -q 'torch==2.13.0+cpu' 2>/dev/null || \
    .venv/bin/python -m pip install -q 'torch==2.13.0+cpu' --index-url https://download.pytorch.org/whl/cpu || \
    .venv/bin/python -m pip install -q torch==2.13.0
fi

echo "[setup] installing iglnav_geo (editable, dev extra${CONSTRAINTS:+, versions from $CONSTRAINTS})"
.venv/bin/python -m pip install -q "${PIN[@]}" -e '.[dev]'
.venv/bin/python -c 'import open3d, gtsam, pycolmap, kiss_icp, skfmm, cv2, torch' 
echo "[setup] done"
