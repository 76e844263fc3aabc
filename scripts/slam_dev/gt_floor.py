"""Dev harness for issue 15: how far apart the two 7-Scenes ground truths are, measured the way the README's ATE is
(SE(3) Umeyama, evo ``-a``), and whether the KinectFusion (KF) poses' extra rotation is a depth-intrinsics /
depth-scale effect.

    python scripts/slam_dev/gt_floor.py [--traj tune=A.npy val=B.npy ...] [--fit-segment tune] [--json OUT]

Per segment (tune = frames 0..299, val = 300..499):
  - ATE of the SfM pseudo ground truth against KF (SE(3) and Sim(3)); the rotation ratio SfM / KF over 10-frame
    windows (summed relative-rotation angles) and per camera axis;
  - for each ``--traj`` (an (N, 4, 4) .npy, e.g. run_slam.py's), ATE against KF, SfM and their pose-wise
    midpoint (:func:`midpoint`), and its rotation ratios against KF and SfM;
  - depth self-consistency of each ground truth under a depth camera with focal ``f`` and depth scale ``s``: frame
    i's depth (every 4th pixel) back-projected with (f, s), moved by the ground truth's relative pose to frame
    i + gap, projected with f and compared with that frame's depth times s (projective association, |dz| truncated
    at 5 cm, mean over the pairs). The (f, s) minimising it is the camera each ground truth is consistent with;
    fitted on ``--fit-segment`` only and then evaluated on the other.

Measured (session 8; 0..299 / 300..499): SfM against KF 3.67 / 2.80 cm ATE (Sim(3) 3.64 / 2.79); over 10-frame
windows SfM rotates 0.939 / 0.930 of KF (camera x 0.887 / 0.890, y 0.917 / 0.915, z 1.038 / 1.022); slam 2.61 / 2.26
cm against KF, 3.45 / 2.10 against SfM, rotating 0.968 / 0.950 of KF and 1.031 / 1.021 of SfM. Depth consistency
(f 545..625 in 5 px, s 0.96..1.04, fitted on 0..299): KF best at f 585, s 1.00 (14.37 mm; 300..499: 580 / 0.98,
14.19 mm at 585 / 1), 18.11 mm at f 550 (the focal a 6% rotation excess would need); SfM 17.22 / 16.75 mm at 585 / 1,
best at 590 / 0.96 (15.65 mm); slam's trajectory 14.27 / 14.66 mm. So the KF poses fit the depth at the nominal
camera: their extra rotation is no depth-intrinsics or depth-scale effect (and slam tracking with f 555 / 570 on
0..299 rotates 0.976 / 0.972 of KF, barely more, at 5.70 / 3.99 cm KF ATE). Against the midpoint of the two
ground truths (each 1.85 / 1.39 cm from it): slam 2.48 / 1.68 cm, open3d 2.03 / 3.76, kiss-icp 3.96 / 4.72.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

SEGMENTS = {"tune": "7scenes-redkitchen", "val": "7scenes-redkitchen-300-499"}
FOCALS = np.arange(545.0, 626.0, 5.0)
SCALES = (0.96, 0.98, 1.0, 1.02, 1.04)
GAPS = (10, 30)
TRUNC = 0.05


def _root(seg: str) -> str:
    return os.path.join(os.path.dirname(__file__), "../../../shared/data", SEGMENTS[seg])


def rotation_ratio(est: np.ndarray, ref: np.ndarray, window: int = 10) -> dict:
    """Summed rotation angle of ``est``'s relative motions over ``window`` frames divided by ``ref``'s; also per
    camera axis (the summed |rotation-vector component| in the window's first camera)."""
    from iglnav_geo.geometry.se3 import inverse, so3_log

    def rv(P):
        D = inverse(P[:-window]) @ P[window:]
        return np.stack([so3_log(R) for R in D[:, :3, :3]])

    a, b = rv(est), rv(ref)
    out = {"total": float(np.linalg.norm(a, axis=1).sum() / np.linalg.norm(b, axis=1).sum())}
    for i, ax in enumerate("xyz"):
        out[ax] = float(np.abs(a[:, i]).sum() / np.abs(b[:, i]).sum())
    return out


def midpoint(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Pose-wise midpoint of two trajectories: positions averaged, each rotation halfway along the geodesic."""
    from iglnav_geo.geometry.se3 import so3_exp, so3_log

    M = A.copy()
    M[:, :3, 3] = (A[:, :3, 3] + B[:, :3, 3]) / 2
    for i in range(len(A)):
        M[i, :3, :3] = A[i, :3, :3] @ so3_exp(0.5 * so3_log(A[i, :3, :3].T @ B[i, :3, :3]))
    return M


def _ates(est, gt) -> dict:
    from iglnav_geo.odometry import ate_rmse

    return {"se3_cm": 100 * ate_rmse(est, gt), "sim3_cm": 100 * ate_rmse(est, gt, scale=True)}


def _depths(seg: str, step: int = 4):
    from iglnav_geo.data import open_dataset

    ds = open_dataset(_root(seg))
    return [f.depth[::step, ::step].astype(np.float64) for f in ds], ds.camera, step


def consistency(depths, cam, step, poses, f: float, s: float) -> float:
    """Mean truncated projective depth disagreement (m) over frame pairs ``GAPS`` apart (every 5th start)."""
    h, w = depths[0].shape
    v, u = np.mgrid[0:h, 0:w]
    u = u.ravel() * step
    v = v.ravel() * step
    errs = []
    for gap in GAPS:
        for i in range(0, len(depths) - gap, 5):
            j = i + gap
            z = s * depths[i].ravel()
            ok = z > 0
            p = np.stack([(u[ok] - cam.cx) / f * z[ok], (v[ok] - cam.cy) / f * z[ok], z[ok]], 1)
            D = np.linalg.inv(poses[j]) @ poses[i]
            q = p @ D[:3, :3].T + D[:3, 3]
            good = q[:, 2] > 0.1
            q = q[good]
            uj = np.round((q[:, 0] / q[:, 2] * f + cam.cx) / step).astype(int)
            vj = np.round((q[:, 1] / q[:, 2] * f + cam.cy) / step).astype(int)
            inside = (uj >= 0) & (uj < w) & (vj >= 0) & (vj < h)
            zj = s * depths[j][vj[inside], uj[inside]]
            dz = np.abs(zj - q[inside, 2]) / s  # in the data's depth units: a scale must not shrink it
            m = zj > 0
            errs.append(float(np.minimum(dz[m], TRUNC).mean()))
    return float(np.mean(errs))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--traj", nargs="*", default=[], help="SEGMENT=FILE.npy")
    ap.add_argument("--fit-segment", default="tune", choices=list(SEGMENTS))
    ap.add_argument("--no-fit", action="store_true")
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.sevenscenes import reader_options

    trajs = {}
    for t in a.traj:
        seg, path = t.split("=", 1)
        trajs.setdefault(seg, []).append(path)
    out = {}
    gts = {}
    for seg in SEGMENTS:
        root = _root(seg)
        kf = open_dataset(root).poses()
        sfm = open_dataset(root, **reader_options(root, None, ground_truth="sfm")).poses()
        gts[seg] = {"kf": kf, "sfm": sfm}
        mid = midpoint(kf, sfm)
        r = {"sfm_vs_kf": {**_ates(sfm, kf), "rotation_ratio_sfm_over_kf": rotation_ratio(sfm, kf),
                           "kf_vs_midpoint": _ates(kf, mid)}}
        for path in trajs.get(seg, []):
            P = np.load(path)
            r[os.path.basename(path)] = {"vs_kf": _ates(P, kf[:len(P)]), "vs_sfm": _ates(P, sfm[:len(P)]),
                                         "vs_midpoint": _ates(P, mid[:len(P)]),
                                         "rotation_ratio_over_kf": rotation_ratio(P, kf[:len(P)]),
                                         "rotation_ratio_over_sfm": rotation_ratio(P, sfm[:len(P)])}
        out[seg] = r
    if not a.no_fit:
        fit = {}
        for seg in SEGMENTS:
            depths, cam, step = _depths(seg)
            fit[seg] = {g: {f"{f:g},{s:g}": consistency(depths, cam, step, gts[seg][g], f, s)
                            for f in FOCALS for s in SCALES} for g in ("kf", "sfm")}
            for path in trajs.get(seg, []):
                P = np.load(path)
                out[seg][os.path.basename(path)]["consistency_585_1_mm"] = \
                    1000 * consistency(depths[:len(P)], cam, step, P, 585.0, 1.0)
        best = {g: min(fit[a.fit_segment][g], key=fit[a.fit_segment][g].get) for g in ("kf", "sfm")}
        other = next(s for s in SEGMENTS if s != a.fit_segment)
        out["consistency"] = {
            "fitted_on": a.fit_segment, "best_f_s": best,
            "at_585_1_mm": {seg: {g: 1000 * fit[seg][g]["585,1"] for g in ("kf", "sfm")} for seg in SEGMENTS},
            "at_best_mm": {seg: {g: 1000 * fit[seg][g][best[g]] for g in ("kf", "sfm")} for seg in SEGMENTS},
            "best_on_other_segment": {g: min(fit[other][g], key=fit[other][g].get) for g in ("kf", "sfm")},
            "curve_s1_mm": {seg: {g: {f"{f:g}": round(1000 * fit[seg][g][f"{f:g},1"], 3) for f in FOCALS}
                               for g in ("kf", "sfm")} for seg in SEGMENTS}}
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    sys.exit(main())
