"""Pose refinement through the renderer where the ground truth is exact: the Replica office0 scan (a real scan,
decimated, vertex colours) seen along its shipped trajectory. RGB-D frames are ray cast from the mesh at the
trajectory's poses (the shipped depth equals that ray cast to under 1 mm: tests/test_data_replica.py), so map and
query poses agree to float precision, unlike 7-Scenes, whose KinectFusion poses disagree with each other by about
1 cm over its 300 frames (tests/test_render_7scenes.py). The protocol: Gaussians (TSDF surfels) from
every 5th of poses 0..299, 10 held-out poses, each perturbed by 10 cm / 5 deg, refined by photometric + depth descent
through the differentiable renderer alone (Adam, then Levenberg-Marquardt; no ICP)."""
from __future__ import annotations

import numpy as np
import pytest

from _tsdf_map import gaussians_from_frames, perturbations
from conftest import shared_path

MAP_POSES = range(0, 300, 5)
HELD_OUT = [2 + 30 * k for k in range(10)]
QUERY_SCALE = 0.25        # 300 x 170 queries
MAP_SCALE = 0.5           # 600 x 340 map frames
VOXEL = 0.02              # TSDF voxel and surfel spacing (m)


class _Frame:
    def __init__(self, rgb, depth, camera, T):
        self.rgb, self.depth, self.camera, self.T_world_cam = rgb, depth, camera, T


@pytest.mark.slow
@pytest.mark.shared_data
def test_replica_photometric_depth_refinement_through_renderer():
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.poses import read_flat_matrices
    from iglnav_geo.geometry import se3
    from iglnav_geo.render import RefineConfig, pose_refine_photometric
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    root = shared_path("replica-office0")
    ds = open_dataset(root)
    traj = read_flat_matrices(root / "office0" / "traj.txt")
    scene = load_scene(root / "office0_mesh.ply", up_axis="z")

    def frame(i, cam):
        rgb, depth = render_rgbd(scene, cam, traj[i])
        return _Frame(rgb, depth, cam, traj[i])

    map_cam, cam = ds.camera.scaled(MAP_SCALE), ds.camera.scaled(QUERY_SCALE)
    g = gaussians_from_frames([frame(i, map_cam) for i in MAP_POSES], voxel=VOXEL).to_torch()
    cfg = RefineConfig(stages=(("adam", 0.5, 30, 0.3), ("gn", 0.5, 6, 0.05), ("gn", 1.0, 4, 0.02)))
    report = []
    for i, xi in zip(HELD_OUT, perturbations(len(HELD_OUT))):
        f = frame(i, cam)
        T, info = pose_refine_photometric(g, cam, f.T_world_cam @ se3.se3_exp(xi), f.rgb, f.depth, config=cfg)
        assert not info["icp_aligned"]
        dt, dr = se3.pose_error(T, f.T_world_cam)
        report.append((i, round(100 * dt, 2), round(float(np.degrees(dr)), 2)))
    print("frame, cm, deg:", report)
    ok = [dt <= 1.0 and dr <= 0.5 for _, dt, dr in report]
    # measured: 10 of 10 within 0.15-0.72 cm / 0.05-0.23 deg (80 s in all); the same with the classic centre
    # depth (RefineConfig(depth_mode="centre"): slanted surfaces render ~1 cm too near) 0 of 10, 1.27-1.92 cm
    assert sum(ok) >= 8, report
    assert all(dt < 3.0 and dr < 1.0 for _, dt, dr in report), report
