#!/usr/bin/env python
"""Run recorded navigation episodes with the current code and compare each episode with the recorded "before" run.

The "before" runs are ``iglnav navigate FILE --agent AGENT --out BEFORE/AGENT-NAME --workers 1 --no-plots`` on the
episode files ``EPISODES/NAME.json.gz`` made with the unchanged code. This script runs the same command with the
code in ``--code`` (default: this checkout) into ``--out/AGENT-NAME`` (``--resume``: finished episodes are kept) and
prints, per episode, what differs: success, steps, STOP called, final position, the path, the goal estimate (its
source and step; its pose within ``--pose-mm`` / ``--pose-deg``), the agent's step logs (coarse targets, stopper
decisions, observation matches, fix checks, rejections, recovery events; timings left out). Exit status 1 when any
episode differs.

    python scripts/compare_behaviour.py                                 # every recorded run, current code
    python scripts/compare_behaviour.py --only igl-a12n --only igl-r0n  # some of them
    python scripts/compare_behaviour.py --no-run --out /tmp/compare_behaviour   # compare finished runs only

The recorded set (``scripts/behaviour/recorded.tar.gz``, unpacked by scripts/behaviour_data.py, made at
c4f5fe6): ``a12n`` = builtin:apartment-12
freeview-narrow n 6 seed 1010, ``a13w`` = builtin:apartment-13 freeview-wide n 6 seed 1021, ``r0n`` =
../shared/data/replica-office0/office0_mesh.ply freeview-narrow n 4 seed 1030 (``iglnav episodes SCENE --protocol P
--n N --seed S --config cap150.json``, ``{"max_steps": 150}``: episodes end after 150 actions, which keeps a
run of the set to about an hour on 2 cores), agents igl and match-only (and explore / frontier on two files).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

RUN_TREE = """
import sys
T = sys.argv[1]
try:  # an editable install maps the package to its own checkout before sys.path is searched: remap it
    import __editable___iglnav_geo_0_1_0_finder as f
    f.MAPPING.update({'iglnav_geo': T + '/iglnav_geo', 'iglnav_geo.networks': T + '/networks',
                      'iglnav_geo.pipelines': T + '/pipelines'})
except ImportError:
    pass
sys.path.insert(0, T)
import iglnav_geo
assert iglnav_geo.__file__.startswith(T + '/'), iglnav_geo.__file__
del sys.argv[1]
sys.argv[0] = 'iglnav'
from iglnav_geo.cli import run
run()
"""


def navigate(code: Path, episodes: Path, agent: str, out: Path) -> int:
    """``iglnav navigate`` with the package imported from ``code`` (the venv's editable install remapped there)."""
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    cmd = [sys.executable, "-c", RUN_TREE, str(code), "navigate", str(episodes), "--agent", agent, "--out", str(out),
           "--workers", "1", "--no-plots", "--quiet", "--resume"]
    return subprocess.call(cmd, env=env)


def load_episodes(run_dir: Path) -> dict:
    """episode id -> the per-episode record of a navigate run (episodes/ID.json)."""
    out = {}
    for p in sorted((run_dir / "episodes").glob("*.json")):
        d = json.loads(p.read_text())
        out[str(d.get("episode_id", p.stem))] = d
    return out


def pose_difference(Ta, Tb) -> tuple[float, float]:
    """(translation mm, rotation deg) between two 4x4 poses given as nested lists."""
    import numpy as np

    A, B = np.asarray(Ta, float), np.asarray(Tb, float)
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3])) * 1000.0
    c = (np.trace(A[:3, :3].T @ B[:3, :3]) - 1.0) / 2.0
    return dt, math.degrees(math.acos(max(-1.0, min(1.0, c))))


LOGS = ("coarse_targets", "stopper_decisions", "observation_matches", "fix_checks", "goal_rejected", "fine",
        "recovery_events", "matches")


def _untimed(v):
    """A log without its timing fields (seconds differ from run to run)."""
    if isinstance(v, list):
        return [_untimed(x) for x in v]
    if isinstance(v, dict):
        return {k: _untimed(x) for k, x in v.items() if k not in ("seconds", "median_seconds")}
    return v


def compare_episode(a: dict, b: dict, pose_mm: float, pose_deg: float) -> list[str]:
    """What differs between the before record ``a`` and the after record ``b`` (empty: the same behaviour)."""
    diffs = []
    if a.get("error") or b.get("error"):
        if a.get("error") != b.get("error"):
            diffs.append(f"error {a.get('error')!r} -> {b.get('error')!r}")
        return diffs
    for k in ("success", "steps", "stop_called", "collisions"):
        if a.get(k) != b.get(k):
            diffs.append(f"{k} {a.get(k)} -> {b.get(k)}")
    fa, fb = a.get("final_position"), b.get("final_position")
    if fa is not None and fb is not None:
        d = math.dist(fa[:2], fb[:2])
        if d > 1e-6:
            diffs.append(f"final position {d * 1000:.1f} mm apart")
    pa, pb = a.get("path_xy") or [], b.get("path_xy") or []
    if pa != pb:
        k = next((i for i, (u, v) in enumerate(zip(pa, pb)) if u != v), min(len(pa), len(pb)))
        diffs.append(f"path differs from step {k}")
    ga, gb = a.get("agent") or {}, b.get("agent") or {}
    for k in ("goal_localized", "goal_source", "goal_step", "goal_confirmed"):
        if k in ga and ga.get(k) != gb.get(k):
            diffs.append(f"{k} {ga.get(k)} -> {gb.get(k)}")
    for k in LOGS:  # the agent's own step logs (timings left out)
        if k in ga and _untimed(ga.get(k)) != _untimed(gb.get(k)):
            diffs.append(f"agent log {k} differs")
    Ta, Tb = ga.get("goal_T_world_cam"), gb.get("goal_T_world_cam")
    if Ta is not None and Tb is not None:
        dt, dr = pose_difference(Ta, Tb)
        if dt > pose_mm or dr > pose_deg:
            diffs.append(f"goal estimate {dt:.2f} mm / {dr:.3f} deg apart")
    return diffs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", default=None, help="folder of the recorded runs AGENT-NAME/")
    ap.add_argument("--episodes", default=None, help="folder of the episode files")
    ap.add_argument("--out", default="/tmp/compare_behaviour", help="folder for the runs with the current code")
    ap.add_argument("--code", default=str(Path(__file__).resolve().parents[1]), help="source tree to run")
    ap.add_argument("--only", action="append", help="AGENT-NAME of a recorded run (repeatable; default: all)")
    ap.add_argument("--no-run", action="store_true", help="compare the runs already in --out, run nothing")
    ap.add_argument("--pose-mm", type=float, default=1.0)
    ap.add_argument("--pose-deg", type=float, default=0.01)
    args = ap.parse_args(argv)
    if args.before is None or args.episodes is None:
        from behaviour_data import recorded

        rec = recorded()
        args.before = args.before or str(rec / "before")
        args.episodes = args.episodes or str(rec)
    before, out = Path(args.before), Path(args.out)
    runs = sorted(p.name for p in before.iterdir() if (p / "episodes").is_dir())
    if args.only:
        runs = [r for r in runs if r in set(args.only)]
    n_eps = n_diff = 0
    for name in runs:
        agent, _, file = name.rpartition("-")
        if not args.no_run:
            navigate(Path(args.code), Path(args.episodes) / f"{file}.json.gz", agent, out / name)
        a, b = load_episodes(before / name), load_episodes(out / name)
        for eid in sorted(a, key=lambda s: (len(s), s)):
            if eid not in b:
                print(f"{name} episode {eid}: not run after")
                continue
            n_eps += 1
            d = compare_episode(a[eid], b[eid], args.pose_mm, args.pose_deg)
            n_diff += bool(d)
            status = "; ".join(d) if d else "same"
            print(f"{name} episode {eid}: success {a[eid].get('success')} steps {a[eid].get('steps')}: {status}")
    print(f"{n_eps} episodes compared, {n_diff} differ")
    return 1 if n_diff else 0


if __name__ == "__main__":
    sys.exit(main())
