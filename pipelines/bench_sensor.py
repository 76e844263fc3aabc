"""``iglnav bench sensor``: 320x240 RGB-D rendering time of the embedded simulator's sensor.

Measured in the same run, on the same poses of ``builtin:apartment-0`` (and the Replica office0 mesh when the
shared data is present):

* ``fast``: :func:`iglnav_geo.sim.sensor.render_rgbd` (Open3D RaycastingScene + one numba pass for colour/depth);
* ``numpy``: the same rays shaded in plain numpy (:func:`render_rgbd_numpy`, the kernel's test reference);
* ``naive_per_ray``: the obvious reference, Moller-Trumbore against every triangle in numpy, timed on a sample of
  pixels and scaled to the full frame (it would take minutes per frame otherwise); its depths also check the fast
  path on those pixels (``max_depth_error_m``).

Target: fast median <= 40 ms on 2 cores.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np


def _poses(grid, rng, n, height):
    from iglnav_geo.sim.motion import camera_pose

    comp = grid.largest_component()
    return [camera_pose(np.r_[grid.sample_navigable(rng, comp), grid.floor_z], rng.uniform(-math.pi, math.pi),
                        height) for _ in range(n)]


def _bench_scene(scene, cam, poses, n_ref_px: int, rng) -> dict:
    from iglnav_geo.sim.sensor import Sensor, render_depth_reference, render_rgbd_numpy

    sensor = Sensor(scene, cam)
    sensor.render(poses[0])  # warm-up: BVH build, numba compile/cache load
    fast, ref_np = [], []
    for T in poses:
        t = time.perf_counter()
        _, d = sensor.render(T)
        fast.append(time.perf_counter() - t)
        t = time.perf_counter()
        render_rgbd_numpy(scene, cam, T, rays_cam=sensor._rays)
        ref_np.append(time.perf_counter() - t)
    naive, err = [], 0.0
    for T in poses[: max(1, len(poses) // 4)]:
        px = np.stack([rng.integers(0, cam.width, n_ref_px), rng.integers(0, cam.height, n_ref_px)], axis=1)
        t = time.perf_counter()
        dr, _ = render_depth_reference(scene, cam, T, px)
        naive.append((time.perf_counter() - t) * (cam.width * cam.height) / n_ref_px)
        _, d = sensor.render(T)
        dr = np.where(np.isfinite(dr) & (dr <= sensor.max_depth), dr, 0.0)
        err = max(err, float(np.abs(dr - d[px[:, 1], px[:, 0]]).max()))
    f, r, nv = float(np.median(fast)), float(np.median(ref_np)), float(np.median(naive))
    return {"triangles": int(len(scene.triangles)), "frames": len(poses),
            "fast_median_s": f, "numpy_median_s": r, "naive_per_ray_median_s": nv,
            "speedup_vs_numpy": r / f, "speedup_vs_naive_per_ray": nv / f,
            "fast_fps": 1.0 / f, "max_depth_error_m": err, "meets_40ms_target": f <= 0.040}


def run(quick: bool = False) -> dict:
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.sim.navigable import build_navgrid
    from iglnav_geo.sim.scenes import load_scene

    rng = np.random.default_rng(0)
    cam = Camera.from_hfov(320, 240, math.radians(120.0))
    n = 8 if quick else 40
    n_ref = 64 if quick else 256
    out = {"bench": "sensor", "resolution": [320, 240], "hfov_deg": 120.0, "cpu_count": os.cpu_count(),
           "reference": "numpy shading of the same rays; naive per-ray Moller-Trumbore (numpy, all triangles, "
                        "scaled from a pixel sample)", "quick": quick, "scenes": {}}
    sc = load_scene("builtin:apartment-0")
    grid = build_navgrid(sc, 0.1, 1.5)
    out["scenes"]["builtin:apartment-0"] = _bench_scene(sc, cam, _poses(grid, rng, n, 1.25), n_ref, rng)
    from pathlib import Path

    replica = Path(os.environ.get("IGLNAV_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" /
                                  "data")) / "replica-office0" / "office0_mesh.ply"
    if replica.is_file():
        rs = load_scene(str(replica))
        rg = build_navgrid(rs, 0.1, 1.5)
        out["scenes"]["replica-office0"] = _bench_scene(rs, cam, _poses(rg, rng, n, 1.25), n_ref // 4, rng)
    main = out["scenes"]["builtin:apartment-0"]
    out["median_s"] = main["fast_median_s"]
    out["ratio_vs_reference"] = main["speedup_vs_naive_per_ray"]
    out["target_s"] = 0.040
    return out
