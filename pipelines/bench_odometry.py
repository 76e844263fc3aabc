"""``iglnav bench odometry``: our KISS-ICP and Open3D odometry against the peers used as they come, same run.

Data: the shared 7-Scenes redkitchen frames (300; 60 with ``quick``), read into memory first so image decoding is
not timed. Figures: ATE RMSE (SE(3)-aligned) and RPE (1 frame) in metres, seconds per frame (mean and median of
the per-frame odometry time), the ratio of our time to the reference's, and the machine load during the run.

References, measured in the same run on the same frames:
- ``kiss_icp_as_is``: ``kiss_icp.kiss_icp.KissICP`` 1.x with its default config except a 5 cm voxel and no deskew
  (an RGB-D frame has no per-point times), on the full-resolution point cloud.
- ``open3d_legacy_hybrid``: ``open3d.pipelines.odometry.compute_rgbd_odometry`` with the hybrid Jacobian and default
  options at full resolution, frame to frame (skipped with ``quick``).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from iglnav_geo.errors import DataError


def _data_root() -> Path:
    root = Path(os.environ.get("IGLNAV_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    p = root / "7scenes-redkitchen"
    if not p.is_dir():
        raise DataError("7-Scenes frames not found", str(p), "the shared data (../shared/data/7scenes-redkitchen)")
    return p


def _stats(poses, gt, times) -> dict:
    from iglnav_geo.odometry import ate_rmse, rpe

    t = np.asarray(times, dtype=np.float64)
    return {"ate_rmse_m": ate_rmse(poses, gt), "rpe_m": rpe(poses, gt, 1),
            "seconds_per_frame_mean": float(t.mean()), "seconds_per_frame_median": float(np.median(t))}


def _ours(frames, method):
    from iglnav_geo.odometry import run_odometry

    times = []

    class Timed:
        def __len__(self):
            return len(frames)

        def __iter__(self):
            last = None
            for f in frames:
                now = time.perf_counter()
                if last is not None:
                    times.append(now - last)
                last = now
                yield f
            times.append(time.perf_counter() - last)

    res = run_odometry(Timed(), method=method)
    return res, times


def _kiss_as_is(frames):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.mapping.voxel_size = 0.05
    cfg.data.deskew = False
    odo = KissICP(cfg)
    poses, times = [], []
    for f in frames:
        pts = f.camera.backproject_depth(f.depth)[f.depth > 0]
        t0 = time.perf_counter()
        odo.register_frame(pts, np.zeros(len(pts)))
        times.append(time.perf_counter() - t0)
        poses.append(odo.last_pose.copy())
    return np.stack(poses), times


def _open3d_legacy(frames):
    import open3d as o3d

    c = frames[0].camera
    intr = o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.fx, c.fy, c.cx, c.cy)
    opt = o3d.pipelines.odometry.OdometryOption()
    jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    T = np.eye(4)
    poses, times, prev = [np.eye(4)], [], None
    for f in frames:
        t0 = time.perf_counter()
        cur = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(f.rgb)), o3d.geometry.Image(np.ascontiguousarray(f.depth)),
            depth_scale=1.0, depth_trunc=4.0, convert_rgb_to_intensity=True)
        if prev is not None:
            ok, trans, _ = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, intr, np.eye(4), jac, opt)
            if ok:
                T = T @ trans
            poses.append(T.copy())
        times.append(time.perf_counter() - t0)
        prev = cur
    return np.stack(poses), times


def run(quick: bool = False) -> dict:
    from iglnav_geo.data import open_dataset

    n = 60 if quick else 300
    ds = open_dataset(_data_root())[:n]
    frames = list(ds)
    gt = ds.poses()
    load0 = os.getloadavg()
    out: dict = {"data": f"7scenes-redkitchen frames 0..{n - 1}", "frames": n, "cpu_count": os.cpu_count(),
                 "quick": quick}
    res, t = _ours(frames, "kiss-icp")
    out["kiss_icp"] = {**_stats(res.poses, gt, t), "tracking": res.health_summary()["tracking"],
                       "config": res.config.kiss.to_dict()}
    P, t = _kiss_as_is(frames)
    out["kiss_icp_as_is"] = _stats(P, gt, t)
    res, t = _ours(frames, "open3d")
    out["open3d"] = {**_stats(res.poses, gt, t), "tracking": res.health_summary()["tracking"]}
    res, t = _ours(frames, "combined")
    out["combined"] = {**_stats(res.poses, gt, t), "tracking": res.health_summary()["tracking"],
                       "pose_sources": res.health_summary()["pose_sources"]}
    if not quick:
        P, t = _open3d_legacy(frames)
        out["open3d_legacy_hybrid"] = _stats(P, gt, t)
    ref = out["kiss_icp_as_is"]["seconds_per_frame_median"]
    out["kiss_icp_time_ratio_vs_as_is"] = out["kiss_icp"]["seconds_per_frame_median"] / ref
    if "open3d_legacy_hybrid" in out:
        out["open3d_time_ratio_vs_legacy"] = (out["open3d"]["seconds_per_frame_median"]
                                              / out["open3d_legacy_hybrid"]["seconds_per_frame_median"])
    out["load_average_1min"] = [load0[0], os.getloadavg()[0]]
    return out
