#!/bin/bash
# Issue 14 "free view once the stopper fires": eval-localization --stage fine --init stopper on held-out simulator
# apartments, one episode file per (apartment, FOV): `iglnav episodes builtin:apartment-A --protocol freeview-P
# --n 4 --seed 0`. Usage: stopper_runs.sh OUTDIR TAU ATTEMPTS A-P [A-P ...]   (e.g. 3-narrow 5-wide)
# One thread; each run's uptime goes to OUTDIR/uptime.log. ATTEMPTS > 3 keeps the walk going after 3 failed
# firings (the 3-firing figure is the attempts list cut at 3: the walk stops at the first localized firing).
# EXTRA='"stopper_yaws": 8' adds eval options (use another OUTDIR: the config file is named by tau only).
set -e
out=$1; tau=$2; att=$3; shift 3
mkdir -p "$out"
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
echo "{\"options\": {\"stopper\": {\"tau\": $tau}, \"stopper_attempts\": $att${EXTRA:+, $EXTRA}}}" > "$out/cfg-tau$tau.json"
for ap in "$@"; do
  a=${ap%-*}; p=${ap#*-}
  ep="$out/ep-a$a-$p.json.gz"
  [ -f "$ep" ] || .venv/bin/iglnav episodes builtin:apartment-$a --protocol freeview-$p --n 4 --seed 0 --out "$ep" --quiet
  echo "$(date +%T) start a$a-$p tau$tau $(uptime)" >> "$out/uptime.log"
  .venv/bin/iglnav eval-localization --episodes "$ep" --stage fine --init stopper --threads 1 \
      --config "$out/cfg-tau$tau.json" --out "$out/R-a$a-$p-tau$tau.json" --quiet --json > "$out/R-a$a-$p-tau$tau.log" 2>&1
  echo "$(date +%T) end a$a-$p tau$tau $(uptime)" >> "$out/uptime.log"
done
