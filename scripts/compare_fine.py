#!/usr/bin/env python
"""Compare the fine stage's per-goal answers of the current code with a recorded "before" run.

Runs ``iglnav eval-localization ... --stage fine`` with the current code (this checkout's ``.venv/bin/iglnav``) and
the same arguments as the recorded run, then compares per goal: the status and the pose (translation within
``--tol-mm``, rotation within ``--tol-deg``); the baseline's status and pose too. Prints every difference and the
largest pose differences; exit 1 when any goal differs.

    scripts/compare_fine.py                                   # the recorded depth run (fine_before.json)
    scripts/compare_fine.py --no-goal-depth --before runs/behaviour_recorded/fine_before_nodepth.json --out /tmp/nd.json
    scripts/compare_fine.py --init perturb:1m,45deg --before runs/behaviour_recorded/fine_before_far.json \
        --out /tmp/far.json
    scripts/compare_fine.py --after R.json                    # compare two existing results, run nothing

The "before" files are written by the same commands with the code to compare against (a worktree of an older
commit); the recorded ones, made at c4f5fe6, are in scripts/behaviour/recorded.tar.gz (unpacked into
runs/behaviour_recorded/ on first use). The environment is the recorded run's:
NUMBA_NUM_THREADS=1, torch threads 1.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = str(ROOT.parent / "shared" / "data" / "7scenes-redkitchen")
ARGS = ["--map-frames", "0:300:4", "--goal-frames", "10:300:40", "--exclude-window", "10", "--stage", "fine",
        "--threads", "1", "--quiet"]


def pose_diff(A, B) -> tuple[float, float]:
    """(translation mm, rotation deg) between two 4x4 poses."""
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    c = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0
    return 1000.0 * dt, math.degrees(math.acos(max(-1.0, min(1.0, c))))


def compare(before: dict, after: dict, tol_mm: float, tol_deg: float) -> tuple[list[str], float, float]:
    """Differences (one line each) and the largest translation (mm) / rotation (deg) difference over both runs'
    poses (the answer and the baseline's)."""
    rows_a = {r["name"]: r for r in before["goals"]}
    rows_b = {r["name"]: r for r in after["goals"]}
    out = []
    if set(rows_a) != set(rows_b):
        out.append(f"goal sets differ: only before {sorted(set(rows_a) - set(rows_b))}, "
                   f"only after {sorted(set(rows_b) - set(rows_a))}")
    max_mm = max_deg = 0.0
    for name in sorted(set(rows_a) & set(rows_b)):
        a, b = rows_a[name], rows_b[name]
        for label, ra, rb in (("", a, b), ("baseline ", a.get("baseline") or {}, b.get("baseline") or {})):
            if ra.get("status") != rb.get("status"):
                out.append(f"{name}: {label}status {ra.get('status')} -> {rb.get('status')} "
                           f"({ra.get('reason', '')!r} -> {rb.get('reason', '')!r})")
            Ta, Tb = ra.get("T_world_cam"), rb.get("T_world_cam")
            if (Ta is None) != (Tb is None):
                out.append(f"{name}: {label}pose {'missing' if Ta is None else 'present'} before, "
                           f"{'missing' if Tb is None else 'present'} after")
                continue
            if Ta is None:
                continue
            mm, deg = pose_diff(Ta, Tb)
            max_mm, max_deg = max(max_mm, mm), max(max_deg, deg)
            if mm > tol_mm or deg > tol_deg:
                out.append(f"{name}: {label}pose differs by {mm:.3f} mm / {deg:.4f} deg")
        if a.get("reason", "") != b.get("reason", "") and a.get("status") == b.get("status"):
            out.append(f"{name}: reason {a.get('reason')!r} -> {b.get('reason')!r}")
        ia, ib = len(a.get("iterations") or []), len(b.get("iterations") or [])
        if ia != ib:
            out.append(f"{name}: iterations {ia} -> {ib}")
    return out, max_mm, max_deg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default=None, help="the recorded run (default: the recorded fine_before.json)")
    ap.add_argument("--after", default=None, help="an existing result to compare (default: run the current code)")
    ap.add_argument("--out", default="/tmp/fine_after.json", help="where the current code's run writes")
    ap.add_argument("--data", default=DATA)
    ap.add_argument("--no-goal-depth", action="store_true")
    ap.add_argument("--init", default="perturb:0.5m,20deg", help="the fine stage's start (as the recorded run)")
    ap.add_argument("--tol-mm", type=float, default=1.0)
    ap.add_argument("--tol-deg", type=float, default=0.01)
    a = ap.parse_args(argv)
    if a.before is None:
        from behaviour_data import recorded

        a.before = str(recorded() / "fine_before.json")
    after_p = a.after
    if after_p is None:
        cmd = [str(ROOT / ".venv" / "bin" / "iglnav"), "eval-localization", a.data, *ARGS, "--init", a.init,
               "--out", a.out]
        if a.no_goal_depth:
            cmd.append("--no-goal-depth")
        env = {**os.environ, "NUMBA_NUM_THREADS": "1"}
        print("running:", " ".join(cmd), flush=True)
        subprocess.run(["nice", "-n", "5", *cmd], check=True, env=env, cwd=ROOT)
        after_p = a.out
    before = json.loads(Path(a.before).read_text())
    after = json.loads(Path(after_p).read_text())
    diffs, mm, deg = compare(before, after, a.tol_mm, a.tol_deg)
    for d in diffs:
        print(d)
    n = len(before["goals"])
    print(f"{n} goals; largest pose difference {mm:.4f} mm / {deg:.5f} deg; "
          f"{len(diffs)} difference(s) (tolerance {a.tol_mm} mm / {a.tol_deg} deg)")
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
