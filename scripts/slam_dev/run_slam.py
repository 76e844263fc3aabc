"""Dev harness for issue 15: ``--method slam`` on a 7-Scenes segment, ATE (SE(3) Umeyama, evo -a) against KF and
SfM, median CPU ms per frame (integration excluded), a hash of the trajectory (determinism), optional config overrides
(``--set``), and ``--retrack``: the experiment of re-tracking every frame against the final map (session 7: RPE
10.5 -> 6.0 mm on 0..299, ATE KF 2.61 -> 2.77 / SfM 3.46 -> 3.34 cm: not adopted). ``--focal`` / ``--depth-scale``:
track with another depth focal / every depth scaled (the intrinsics question of gt_floor.py; the colour is still
registered at the data's 585).

Session 8, one thread, load 10-14 (KF / SfM ATE cm, 1-frame RPE mm against KF; default 2.61 / 3.45 / 10.4 on
0..299, 2.26 / 2.10 / 10.8 on 300..499): Kinect-noise proxy ``slam.track.depth_max=3.0`` 2.59 / 3.45 / 10.4;
``slam.integrate_every`` 2: 2.67 / 3.35 / 10.9 (300..499: 2.27 / 2.32 / 10.7), 1: 2.80 / 3.33 / 11.4; dense edges
weighted by their point-to-plane Gauss-Newton information instead of isotropic sigmas (commit 30e396d,
``dense_information``): 3.59 / 3.30 / 7.6 (300..499: 2.41 / 1.56 / 7.0), with the Kinect sigma ~ z^2 weights
3.66 / 3.32 / 8.1, scaled for sigma 5 mm 3.09 / 3.38 / 11.4, 2 cm 3.77 / 3.27 / 6.1. Each moves KF and SfM in
opposite directions; none was adopted.

    python scripts/slam_dev/run_slam.py tune|val [--frames N] [--set slam.dense_radius_m=1.2 ...] [--json OUT]
        [--focal F] [--depth-scale S]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np


def _apply(cfg, assignments):
    import dataclasses

    for a in assignments:
        key, val = a.split("=", 1)
        obj = cfg
        *path, last = key.split(".")
        for p in path:
            obj = getattr(obj, p)
        cur = getattr(obj, last)
        v = json.loads(val)
        if isinstance(cur, tuple):
            v = tuple(v)
        setattr(obj, last, v)
        assert dataclasses.is_dataclass(obj)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("segment", choices=["tune", "val"])
    ap.add_argument("--frames", type=int, default=0)
    ap.add_argument("--set", nargs="*", default=[])
    ap.add_argument("--json", default="")
    ap.add_argument("--retrack", action="store_true", help="experiment: re-track every frame against the final map")
    ap.add_argument("--focal", type=float, default=0.0,
                    help="diagnostic: track with this depth focal (fx = fy) instead of the data's (gt_floor.py)")
    ap.add_argument("--depth-scale", type=float, default=1.0, help="diagnostic: every depth map times this")
    a = ap.parse_args()
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.sevenscenes import reader_options
    from iglnav_geo.odometry import Tracker, ate_rmse, rpe
    from iglnav_geo.odometry.run import OdometryConfig

    root = os.path.join(os.path.dirname(__file__), "../../../shared/data",
                        "7scenes-redkitchen" if a.segment == "tune" else "7scenes-redkitchen-300-499")
    ds = open_dataset(root)
    n = a.frames or len(ds)
    ds = ds[:n]
    frames = list(ds)
    if a.focal or a.depth_scale != 1.0:
        import dataclasses

        cam = frames[0].camera
        if a.focal:
            cam = dataclasses.replace(cam, fx=a.focal, fy=a.focal)
        frames = [dataclasses.replace(f, camera=cam, depth=(f.depth * a.depth_scale).astype(f.depth.dtype))
                  for f in frames]
    gt = ds.poses()
    sfm = open_dataset(root, **reader_options(root, None, ground_truth="sfm")).poses()[:n]
    cfg = OdometryConfig()
    _apply(cfg, a.set)
    tr = Tracker("slam", cfg)
    t0 = time.perf_counter()
    for f in frames:
        tr.track(f)
    wall = time.perf_counter() - t0
    P = tr.slam.trajectory()
    extra = {}
    if a.retrack:
        sl = tr.slam
        acc = 0
        for i, f in enumerate(frames):
            kf, rel = sl._frames[i]
            T = sl.graph.poses[kf] @ rel
            T2, info = sl.tracker.refine(sl._g, f.rgb, f.depth, T)
            if info["accepted"]:
                sl._frames[i] = (kf, np.linalg.inv(sl.graph.poses[kf]) @ T2)
                acc += 1
        extra = {"retracked": acc, "before_retrack": {"ate_kf_cm": 100 * ate_rmse(P, gt),
                                                      "ate_sfm_cm": 100 * ate_rmse(P, sfm)}}
        P = sl.trajectory()
    rep = tr.slam.report()
    out = {"segment": a.segment, "frames": n, "set": a.set, "focal": a.focal, "depth_scale": a.depth_scale, "ate_kf_cm": 100 * ate_rmse(P, gt),
           "ate_sfm_cm": 100 * ate_rmse(P, sfm),
           **extra, "rpe_mm": 1000 * rpe(P, gt, 1),
           "cpu_ms_median": 1000 * rep["cpu_seconds_per_frame_median"], "wall_s": wall,
           "keyframes": len(rep["keyframes"]), "counts": rep["counts"],
           "hash": hashlib.sha1(np.ascontiguousarray(P).tobytes()).hexdigest()[:12], "load": os.getloadavg()[0]}
    print(json.dumps(out))
    if a.json:
        np.save(a.json.replace(".json", ".npy"), P)
        with open(a.json, "w") as fh:
            json.dump(out, fh)


if __name__ == "__main__":
    sys.exit(main())
