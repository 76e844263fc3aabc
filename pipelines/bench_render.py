"""``iglnav bench render``: the numba tile renderer against the pure-torch reference, same scene, same run.

Default depth mode ("surface"); the "centre" depth is timed in the same run for its cost.
Scene: 200k flat Gaussians (1.5 cm discs, opacity 0.8, random colours, SH degree 0) on the walls, floor and ceiling
of a 6 x 5 x 3 m room, seen from a corner looking across it (z-up world, camera at 1.4 m). Figures are medians
over repetitions, seconds; speedups are reference / fast on the same frame.
"""
from __future__ import annotations

import os
import statistics
import time

import numpy as np


def room_scene(n: int = 200_000, seed: int = 0, size=(6.0, 5.0, 3.0)):
    """Gaussians (numpy) on the six faces of an axis-aligned room [0, sx] x [0, sy] x [0, sz], area-proportional."""
    from iglnav_geo.gaussians.types import Gaussians

    rng = np.random.default_rng(seed)
    sx, sy, sz = size
    faces = [  # (fixed axis, value, area)
        (0, 0.0, sy * sz), (0, sx, sy * sz), (1, 0.0, sx * sz), (1, sy, sx * sz), (2, 0.0, sx * sy), (2, sz, sx * sy)]
    areas = np.array([f[2] for f in faces])
    face = rng.choice(len(faces), size=n, p=areas / areas.sum())
    means = rng.uniform(0, 1, (n, 3)) * np.array(size)
    quats = np.zeros((n, 4))
    for i, (ax, val, _) in enumerate(faces):
        m = face == i
        means[m, ax] = val
        # flat axis (local z) along the face normal: rotate local z onto world axis ax
        quats[m] = {0: [np.sqrt(0.5), 0, np.sqrt(0.5), 0], 1: [np.sqrt(0.5), -np.sqrt(0.5), 0, 0],
                    2: [1.0, 0, 0, 0]}[ax]
    scales = np.tile(np.array([0.015, 0.015, 0.002]), (n, 1)) * rng.uniform(0.7, 1.4, (n, 1))
    # smooth colour field plus noise, so images are not pure noise
    rgb = np.clip(0.5 + 0.3 * np.sin(means[:, [0, 1, 2]] * [2.0, 3.0, 1.5]) + rng.normal(0, 0.05, (n, 3)), 0, 1)
    return Gaussians.from_rgb(means.astype(np.float32), quats.astype(np.float32), scales.astype(np.float32),
                              np.full(n, 0.8, np.float32), rgb.astype(np.float32))


def corner_pose() -> np.ndarray:
    """Camera at (0.5, 0.5, 1.4) looking at the room's far corner, level (OpenCV camera, z-up world)."""
    from iglnav_geo.geometry.se3 import look_at

    return look_at([0.5, 0.5, 1.4], [6.0, 5.0, 1.2])


def _median_time(fn, reps: int) -> float:
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts)


def run(quick: bool = False) -> dict:
    import torch

    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.render import rasterize

    n = 200_000
    g = room_scene(n).to_torch()
    T = torch.as_tensor(corner_pose(), dtype=torch.float32)
    cam_s = Camera.from_hfov(320, 240, np.deg2rad(90.0))
    cam_l = Camera.from_hfov(640, 480, np.deg2rad(90.0))
    reps = 3 if quick else 15
    ref_reps = 1 if quick else 3

    def fwd(cam, backend, depth_mode="surface"):
        with torch.no_grad():
            return rasterize(g, cam, T, backend=backend, depth_mode=depth_mode)

    def fwd_bwd(cam, backend, depth_mode="surface"):
        xi = torch.zeros(6, requires_grad=True)
        rgb, depth, alpha, _ = rasterize(g, cam, T, backend=backend, pose_delta=xi, depth_mode=depth_mode)
        loss = rgb.sum() + depth.sum() + alpha.sum()
        loss.backward()
        return xi.grad

    fwd(cam_s, "numba")  # JIT compile / load the cache outside the timings
    fwd_bwd(cam_s, "numba")
    meta = fwd(cam_s, "numba")[3]
    meta_l = fwd(cam_l, "numba")[3]
    res = {
        "scene": f"room 6x5x3 m, {n} flat Gaussians, corner view, hfov 90 deg",
        "n_gaussians": n,
        "n_visible_320x240": meta["n_visible"],
        "n_intersections_320x240": meta["n_intersections"],
        "n_intersections_640x480": meta_l["n_intersections"],
        "threads_torch": torch.get_num_threads(),
        "threads_numba": int(__import__("numba").get_num_threads()),
        "load_avg_1min": os.getloadavg()[0],
        "reps": reps,
        "forward_320x240_s": _median_time(lambda: fwd(cam_s, "numba"), reps),
        "forward_backward_pose_320x240_s": _median_time(lambda: fwd_bwd(cam_s, "numba"), reps),
        "forward_640x480_s": _median_time(lambda: fwd(cam_l, "numba"), reps),
        # the classic centre depth (no per-pixel surface depth), same kernels: what the surface depth costs
        "forward_320x240_centre_depth_s": _median_time(lambda: fwd(cam_s, "numba", "centre"), reps),
        "forward_backward_pose_320x240_centre_depth_s": _median_time(lambda: fwd_bwd(cam_s, "numba", "centre"), reps),
    }
    res["surface_vs_centre_forward"] = res["forward_320x240_s"] / res["forward_320x240_centre_depth_s"]
    res["surface_vs_centre_forward_backward"] = (res["forward_backward_pose_320x240_s"]
                                                 / res["forward_backward_pose_320x240_centre_depth_s"])
    res["reference_reps"] = ref_reps
    res["reference_forward_320x240_s"] = _median_time(lambda: fwd(cam_s, "torch"), ref_reps)
    res["reference_forward_backward_pose_320x240_s"] = _median_time(lambda: fwd_bwd(cam_s, "torch"), ref_reps)
    res["speedup_forward_320x240"] = res["reference_forward_320x240_s"] / res["forward_320x240_s"]
    res["speedup_forward_backward_320x240"] = (res["reference_forward_backward_pose_320x240_s"]
                                               / res["forward_backward_pose_320x240_s"])
    res["load_avg_1min_end"] = os.getloadavg()[0]
    res["targets"] = {"forward_320x240_s": 0.100, "forward_backward_pose_320x240_s": 0.250,
                      "forward_640x480_s": 0.250, "speedup": 5.0}
    return res
