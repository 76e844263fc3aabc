#!/usr/bin/env bash
# Test-only set-up: Debian's Chromium, so tests/test_report.py and the demo test open report.html in a real
# headless browser. Not needed to run the project; without it those checks skip with the reason.
set -uo pipefail
if command -v chromium >/dev/null 2>&1; then exit 0; fi
SUDO=""
if [[ $(id -u) -ne 0 ]] && command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "[setup] no apt-get: the browser tests will skip (install chromium to run them)"; exit 0
fi
echo "[setup] installing chromium (test extra: the HTML report is checked in a real browser)"
$SUDO apt-get update -qq || true
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null \
  || echo "[setup] chromium could not be installed: the browser tests will skip"
exit 0
