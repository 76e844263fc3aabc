"""Tables for `eval-localization --stage fine --init stopper` runs (scripts/fine_dev/stopper_runs.sh): per FOV,
the goals, firings, recall at 10 cm / 5 deg (over all goals and over the goals where the stopper fired), with the
walk cut at K firings (``replay_firings``), CPU seconds per localization, and every failed firing.

    .venv/bin/python scripts/fine_dev/stopper_table.py /tmp/w22/R-a3-narrow-tau20.json ... [--attempts 3]
        [--min-inliers N]   # a gate: the fine stage only at firings with more than N stopper inliers
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from pipelines.eval_fine import replay_firings  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("results", nargs="+")
    ap.add_argument("--attempts", type=int, default=3)
    ap.add_argument("--min-inliers", type=int, default=None)
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--sweep", action="store_true", help="every recorded firing: stopper inliers against outcome")
    a = ap.parse_args(argv)
    by_fov: dict = {}
    fails, cpu = [], []
    for f in a.results:
        R = json.load(open(f))
        m = re.search(r"R-(a\d+)-(\w+)-tau(\d+)", Path(f).name)
        for g in R["goals"]:
            fov = g.get("fov_split") or (m.group(2) if m else "?")
            atts = (g.get("stopper") or {}).get("attempts") or []
            gate = (lambda t: t["inliers"] > a.min_inliers) if a.min_inliers is not None else None
            out = replay_firings(atts, a.attempts, gate)
            d = by_fov.setdefault(fov, {"goals": 0, "fired": 0, "ok": 0, "first_ok": 0, "runs": 0, "eps": []})
            d["goals"] += 1
            d["eps"].append(f"{m.group(1) if m else f}:{g.get('episode_id')}")
            if out["fired"]:
                d["fired"] += 1
            d["ok"] += out["ok"]
            d["first_ok"] += out["first_ok"]
            d["runs"] += len(out["used"])
            cpu += [t["cpu_seconds"] for t in out["used"]]
            for t in out["used"]:
                if not t["ok"]:
                    fi = t.get("first_iteration") or {}
                    fails.append(f"{m.group(1) if m else f} {fov} ep {g.get('episode_id')}: fired at "
                                 f"{t['fired_at_m']:.1f} m, {t['inliers']} stopper inliers, start "
                                 f"{t.get('init_translation_cm', float('nan')) / 100:.2f} m / "
                                 f"{t.get('init_rotation_deg', float('nan')):.0f} deg off, {t['status']}: "
                                 f"{t.get('reason')} (first render: {fi.get('matches')} matches, "
                                 f"{fi.get('verified')} verified)")
    for fov, d in sorted(by_fov.items()):
        print(f"{fov}: goals {d['goals']}, fired {d['fired']}, within 10 cm / 5 deg {d['ok']} "
              f"({d['ok'] / max(d['fired'], 1):.0%} of fired, {d['ok'] / max(d['goals'], 1):.0%} of all), "
              f"first firing {d['first_ok']}, fine runs {d['runs']}")
        if a.verbose:
            print("   episodes:", " ".join(d["eps"]))
    tot = {k: sum(d[k] for d in by_fov.values()) for k in ("goals", "fired", "ok", "first_ok", "runs")}
    print(f"all: {tot} -> {tot['ok'] / max(tot['fired'], 1):.0%} of fired, {tot['ok'] / max(tot['goals'], 1):.0%}"
          f" of all")
    if cpu:
        import numpy as np
        print(f"CPU s per localization: median {np.median(cpu):.2f}, range {min(cpu):.2f}-{max(cpu):.2f}")
    if a.verbose:
        print("\n".join(fails))
    if a.sweep:
        allf = []
        for f in a.results:
            for g in json.load(open(f))["goals"]:
                for t in (g.get("stopper") or {}).get("attempts") or []:
                    ok = replay_firings([t], 1)["ok"]
                    allf.append((t["inliers"], ok, t["fired_at_m"], t.get("init_rotation_deg")))
        for lo, hi in ((0, 22), (23, 25), (26, 29), (30, 39), (40, 10 ** 6)):
            sel = [x for x in allf if lo <= x[0] <= hi]
            print(f"stopper inliers {lo}-{hi if hi < 10 ** 6 else 'up'}: firings {len(sel)}, localized within "
                  f"10 cm / 5 deg {sum(x[1] for x in sel)}; fired at median "
                  f"{sorted(x[2] for x in sel)[len(sel) // 2] if sel else float('nan'):.1f} m")


if __name__ == "__main__":
    main()
