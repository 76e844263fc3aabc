"""Dev (issue 14, no goal depth against KF): does the colour evidence fit the KinectFusion pose of a colour goal?

Per goal, on its cached KF-posed map (build_maps.py): the no-depth localizer from the eval's perturbed start gives
``found``; then the map is rendered AT THE KF TRUTH (the view most favourable to KF), matched with the goal photo and
lifted to 2D-3D pairs, and pycolmap LO-RANSAC + refinement on those pairs gives ``best`` (the pose the colour
evidence prefers). For best's inliers: the median reprojection error (px at the 320-px match scale) at KF truth,
at the aligned SfM pose, at best and at found, and the share within 2 px. With goal depth (geometry only, the
evidence the KF poses were tracked on): the depth localizer's pose from the same start, its distance to best.

    .venv/bin/python scripts/fine_dev/kf_fit.py DATA MAPDIR GOALFRAMES [OUT.json]
"""
import json
import math
import sys
from pathlib import Path

import numpy as np

from iglnav_geo.data import open_dataset
from iglnav_geo.data.selection import parse_slice
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.geometry import se3
from iglnav_geo.localize.fine import FineConfig, FineLocalizer, absolute_pose, reprojection_px, resize_goal
from iglnav_geo.pipelines.eval_fine import fine_errors, goal_rng, perturb

data, mapdir, goalf = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
out = sys.argv[4] if len(sys.argv) > 4 else None
kf = open_dataset(data, ground_truth="kinectfusion")
sfm = open_dataset(data, ground_truth="sfm")
rows = []
for i in list(range(len(kf)))[parse_slice(goalf, "g")]:
    z = np.load(mapdir / f"map-{i:06d}.npz")
    g = Gaussians(**{k: z[k] for k in z.files})
    goal, T_kf = kf.goal_image(i, name=f"frame-{i:06d}", depth=False)
    goal_d, _ = kf.goal_image(i, name=f"frame-{i:06d}", depth=True)
    _, T_sfm = sfm.goal_image(i, name=f"frame-{i:06d}")
    T_kf, T_sfm = np.asarray(T_kf, float), np.asarray(T_sfm, float)
    T0 = perturb(T_kf, 0.5, 20.0, goal_rng(0, goal.name))
    loc = FineLocalizer(g, FineConfig(baseline=False))
    r = loc.localize(goal, T0)
    rd = loc.localize(goal_d, T0)
    # the colour evidence at the KF truth: render there, match, lift, absolute pose
    cfg = loc.config
    scale = min(1.0, cfg.match_width / goal.rgb.shape[1])
    rgb_s, _, cam = resize_goal(np.asarray(goal.rgb), None, goal.camera, scale)
    from iglnav_geo.render.refine import _cull

    gc = _cull(loc.g, cam, T_kf, float(cfg.cull_margin))
    o = loc._observe(gc, cam, [T_kf], rgb_s, None)[0]
    uv, X = o["uv_goal"], o["X_world"]
    pnp = absolute_pose(uv, X, cam, cfg.pnp_px, False, cfg.seed)
    row = {"goal": i, "pairs": int(len(uv)), "found_status": r.status, "depth_status": rd.status,
           "kf_vs_sfm": fine_errors(T_sfm, T_kf)}
    row["found_vs_kf"] = fine_errors(r.T_world_cam, T_kf)
    row["found_vs_sfm"] = fine_errors(r.T_world_cam, T_sfm)
    row["depth_vs_kf"] = fine_errors(rd.T_world_cam, T_kf)
    if pnp is not None:
        T_b, _, inl = pnp
        row["inliers"] = int(inl.sum())
        row["best_vs_kf"] = fine_errors(T_b, T_kf)
        row["best_vs_sfm"] = fine_errors(T_b, T_sfm)
        row["best_vs_depth"] = fine_errors(T_b, rd.T_world_cam)
        row["found_vs_best"] = fine_errors(r.T_world_cam, T_b)
        for name, T in (("kf", T_kf), ("sfm", T_sfm), ("best", T_b), ("found", r.T_world_cam)):
            e = reprojection_px(np.asarray(T, float), cam, uv[inl], X[inl])
            row[f"px_{name}"] = float(np.median(e))
            row[f"within2_{name}"] = float(np.mean(e <= 2.0))
        # the camera-frame offset best - KF (is it one rigid offset for all goals: a calibration error?)
        d = se3.inverse(T_kf) @ T_b
        row["best_in_kf_cam_cm"] = (100 * d[:3, 3]).tolist()
        row["best_in_kf_cam_rotvec_deg"] = np.degrees(se3.so3_log(d[:3, :3])).tolist()
    row["T"] = {k: np.asarray(v, float).tolist() for k, v in (("kf", T_kf), ("sfm", T_sfm), ("found", r.T_world_cam),
                                                               ("depth", rd.T_world_cam))}
    if pnp is not None:
        row["T"]["best"] = pnp[0].tolist()
    rows.append(row)
    f = lambda k: "%5.2f/%4.2f" % tuple(row.get(k, (math.nan, math.nan)))
    print(f"{i:4d} pairs {row['pairs']:4d} inl {row.get('inliers', 0):4d}  px kf {row.get('px_kf', math.nan):5.2f} "
          f"sfm {row.get('px_sfm', math.nan):5.2f} best {row.get('px_best', math.nan):5.2f} found "
          f"{row.get('px_found', math.nan):5.2f} | <=2px kf {row.get('within2_kf', 0):.2f} best "
          f"{row.get('within2_best', 0):.2f} | best-kf {f('best_vs_kf')} best-sfm {f('best_vs_sfm')} "
          f"kf-sfm {f('kf_vs_sfm')} found-kf {f('found_vs_kf')} depth-kf {f('depth_vs_kf')} "
          f"best-depth {f('best_vs_depth')} found-best {f('found_vs_best')}", flush=True)
if out:
    Path(out).write_text(json.dumps(rows, indent=1))


def med(key, j=None):
    v = [r[key] if j is None else r[key][j] for r in rows if key in r]
    return float(np.median(v)) if v else math.nan


print(f"MEDIAN px kf {med('px_kf'):.2f} sfm {med('px_sfm'):.2f} best {med('px_best'):.2f} found {med('px_found'):.2f}"
      f" | <=2px kf {med('within2_kf'):.2f} best {med('within2_best'):.2f} | best-kf {med('best_vs_kf', 0):.2f} cm "
      f"{med('best_vs_kf', 1):.2f} deg, best-sfm {med('best_vs_sfm', 0):.2f} cm {med('best_vs_sfm', 1):.2f} deg, "
      f"kf-sfm {med('kf_vs_sfm', 0):.2f} cm {med('kf_vs_sfm', 1):.2f} deg, best-depth {med('best_vs_depth', 0):.2f} cm "
      f"{med('best_vs_depth', 1):.2f} deg, found-best {med('found_vs_best', 0):.2f} cm {med('found_vs_best', 1):.2f} deg")
off = np.array([r["best_in_kf_cam_cm"] + r["best_in_kf_cam_rotvec_deg"] for r in rows if "best_in_kf_cam_cm" in r])
if len(off):
    print("best - KF in the KF camera frame (x, y, z cm; rotation vector deg): mean", np.round(off.mean(0), 2),
          "std", np.round(off.std(0), 2))
