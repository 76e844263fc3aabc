"""Stopper samples on simulator episodes for calibrating its decision (issue 14), and their precision / recall.

``run``: one row per (episode, agent pose) with the F-matrix inliers, the pose check's figures
(``Stopper.check``'s ``info["pose"]``) and the truth (``goal_in_view``: within 2 m and >= 30% overlap), on the map
``eval-localization --episodes`` builds; episodes ``generate_episodes(scene, protocol, N, seed=SEED)`` written
beside OUT; optional StopperConfig fields as JSON. ``table``: precision / recall of the F-matrix count alone
(``F > tau``) and with the pose check (``min_pose_inliers``, ``max_distance_m``), pooled and per FOV.

    .venv/bin/python scripts/fine_dev/stopper_calib.py run builtin:apartment-7 freeview-wide 8 7 \\
        /tmp/cal/a7-wide.json ['{StopperConfig fields json}']
    .venv/bin/python scripts/fine_dev/stopper_calib.py table /tmp/cal/a*-*.json [--tau 22] [--min-pose 12] [--max-m 3]

``stopper_s7/calibration.json.gz``: the session-7 rows (tuning apartments 7 and 101-104, 8 episodes each per
FOV, seed 7, the default stopper).
"""
from __future__ import annotations

import argparse
import gzip
import json
import time
from pathlib import Path

import numpy as np


def run(scene_id: str, protocol: str, n: int, seed: int, out: str, stopper_options: dict):
    from iglnav_geo.pipelines.calibrate_stopper import stopper_samples
    from iglnav_geo.sim.episodes import generate_episodes, save_episodes
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    ep = Path(out).with_suffix(".episodes.json.gz")
    save_episodes(ep, generate_episodes(load_scene(scene_id), get_protocol(protocol), n, seed=seed,
                                        scene_id=scene_id))
    t0 = time.perf_counter()
    rows = [{**r, "protocol": protocol} for r in stopper_samples(str(ep), stopper_options=stopper_options)]
    Path(out).write_text(json.dumps({"rows": rows, "seconds": time.perf_counter() - t0}))


def load_rows(files) -> list:
    rows = []
    for f in files:
        with (gzip.open(f, "rt") if str(f).endswith(".gz") else open(f)) as fh:
            rows += json.load(fh)["rows"]
    return rows


def precision_recall(rows: list, tau: int, min_pose: int, max_m: float) -> dict:
    """Per rule ("F" alone, "F+pose") and split (all, narrow, wide): fires, tp, fp, precision, recall."""
    F = np.array([r["inliers"] for r in rows])
    P = np.array([(r.get("pose") or {}).get("inliers", 0) for r in rows])
    D = np.array([(r.get("pose") or {}).get("distance_m") or np.inf for r in rows])
    gt = np.array([r["in_view"] for r in rows], bool)
    wide = np.array(["wide" in r.get("protocol", "") for r in rows])
    out = {}
    for rule, fire in (("F", F > tau), ("F+pose", (F > tau) & (P >= min_pose) & (D <= max_m))):
        for split, sel in (("all", np.ones(len(rows), bool)), ("narrow", ~wide), ("wide", wide)):
            f, g = fire[sel], gt[sel]
            tp, fp, fn = int((f & g).sum()), int((f & ~g).sum()), int((~f & g).sum())
            out[f"{rule} {split}"] = {"fires": int(f.sum()), "tp": tp, "fp": fp,
                                      "precision": tp / (tp + fp) if tp + fp else 1.0,
                                      "recall": tp / (tp + fn) if tp + fn else 0.0}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    for k in ("scene", "protocol", "n", "seed", "out"):
        r.add_argument(k)
    r.add_argument("options", nargs="?", default="{}")
    t = sub.add_parser("table")
    t.add_argument("rows", nargs="+")
    t.add_argument("--tau", type=int, default=22)
    t.add_argument("--min-pose", type=int, default=12)
    t.add_argument("--max-m", type=float, default=3.0)
    a = ap.parse_args(argv)
    if a.cmd == "run":
        run(a.scene, a.protocol, int(a.n), int(a.seed), a.out, json.loads(a.options))
        return
    rows = load_rows(a.rows)
    print(f"{len(rows)} poses, {sum(r['in_view'] for r in rows)} in view")
    for k, v in precision_recall(rows, a.tau, a.min_pose, a.max_m).items():
        print(f"{k:16s} fires {v['fires']:4d}  tp {v['tp']:3d}  fp {v['fp']:3d}  precision {v['precision']:.2f}  "
              f"recall {v['recall']:.3f}")


if __name__ == "__main__":
    main()
