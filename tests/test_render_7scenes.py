"""Real data: a geometric Gaussian initialisation from every 5th 7-Scenes redkitchen frame, rendered at 10 held-out
poses (PSNR, median depth error), and photometric + depth pose refinement from a 10 cm / 5 deg perturbation, on the
validation segment (frames 300..499) against the KinectFusion ground truth. The reader registers colour to depth
(colour sampled into the depth camera through the colour calibration), so the map's colours and the query photos
agree."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from _tsdf_map import downsample, gaussians_from_frames, perturbations, psnr
from conftest import shared_path

MAP_FRAMES = range(0, 300, 5)
HELD_OUT = [2 + 30 * k for k in range(10)]   # never in the map; each lies between two map frames
SCALE = 0.5                                  # render / compare at 320 x 240
PSNR_MIN = 20.0                               # measured 21.4-24.4 dB, median 22.2 (registered colour)


VALIDATION = "7scenes-redkitchen-300-499"      # figures reported from the segment nothing was tuned on
VAL_MAP_FRAMES = range(0, 200, 5)
VAL_HELD_OUT = [2 + 20 * k for k in range(10)]
GROUND_TRUTH = "kinectfusion"                 # the .pose.txt poses; "sfm" is measured in the report, not asserted


@pytest.mark.slow
@pytest.mark.shared_data
@pytest.mark.parametrize("polish", [False, True], ids=["icp", "icp+photometric"])
def test_7scenes_render_and_pose_refinement(polish):
    """Registered frames (colour sampled into the depth camera), validation segment, KinectFusion ground truth.
    Measured: PSNR 21.4-24.4 dB (median 22.2), depth error 5.2-11.6 mm (median 6.6); ICP alone
    0.81 cm / 0.37 deg median, 7 of 10 within 1 cm / 0.5 deg, worst 2.4 cm / 0.86 deg; with the photometric
    polish after ICP 0.93 cm / 0.47 deg, 4 of 10, worst 3.0 cm / 0.91 deg: with
    registered colour the polish costs no centimetres, but it does not beat ICP against this ground
    truth (whose poses disagree with each other by about 1 cm: the last test below)."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.geometry import se3
    from iglnav_geo.render import pose_refine_photometric, rasterize
    from iglnav_geo.render.refine import RefineConfig

    ds = open_dataset(shared_path(VALIDATION), ground_truth=GROUND_TRUTH)
    assert ds.meta["registration"]["model"] == "colour_to_depth"
    g = gaussians_from_frames([ds[i] for i in VAL_MAP_FRAMES]).to_torch()
    cam = ds.camera.scaled(SCALE)
    cfg = RefineConfig(photometric_after_icp=polish)
    report = []
    for i, xi in zip(VAL_HELD_OUT, perturbations(len(VAL_HELD_OUT))):   # 10 cm / 5 deg in random directions
        f = ds[i]
        rgb_t, depth_t = downsample(f, cam)
        T_true = f.T_world_cam
        with torch.no_grad():
            rgb, depth, alpha, _ = rasterize(g, cam, torch.as_tensor(T_true, dtype=torch.float32))
        cover = alpha.numpy() > 0.5
        p = psnr(rgb.clamp(0, 1).numpy()[cover], rgb_t[cover] / 255.0)
        both = cover & (depth_t > 0)
        dep_err = float(np.median(np.abs(depth.numpy()[both] - depth_t[both])))
        T, info = pose_refine_photometric(g, cam, T_true @ se3.se3_exp(xi), rgb_t, depth_t, config=cfg)
        dt, dr = se3.pose_error(T, T_true)
        report.append({"frame": i, "psnr_db": p, "coverage": float(cover.mean()), "median_depth_err_m": dep_err,
                       "final_t_m": dt, "final_r_deg": float(np.degrees(dr))})
    print(json.dumps(report, indent=1))
    if os.environ.get("IGLNAV_TEST_REPORT"):
        with open(os.environ["IGLNAV_TEST_REPORT"], "w") as fh:
            json.dump(report, fh, indent=1)
    psnrs = [r["psnr_db"] for r in report]
    deps = [r["median_depth_err_m"] for r in report]
    print(f"PSNR {min(psnrs):.1f}-{max(psnrs):.1f} dB (median {np.median(psnrs):.1f}), depth error "
          f"{1000 * min(deps):.1f}-{1000 * max(deps):.1f} mm (median {1000 * np.median(deps):.1f})")
    assert np.median(psnrs) > PSNR_MIN
    assert np.median(deps) < 0.015
    t = [r["final_t_m"] for r in report]
    r = [r["final_r_deg"] for r in report]
    within = sum(a <= 0.01 and b <= 0.5 for a, b in zip(t, r))
    assert max(t) < 0.035 and max(r) < 1.2, report
    assert np.median(t) < 0.011 and np.median(r) < 0.55, report
    assert within >= (6 if not polish else 3), report
    # 8 of 10 within 1 cm / 0.5 deg is not asserted: this ground truth is ~1 cm
    # inconsistent (test_7scenes_ground_truth_is_inconsistent_across_the_sequence); measured 7 of 10 with ICP


@pytest.mark.slow
@pytest.mark.shared_data
def test_7scenes_pose_refinement_local_map():
    """The accuracy of the refinement where the map agrees with the ground truth: Gaussians from the 7 map frames
    (every 5th) around each held-out frame, so the ground truth's drift over the 300 frames does not enter (with
    the whole map, the minimum near the true pose is 0.5-1.5 cm off: the test above). Measured: 9 of 10 within
    0.13-0.73 cm / 0.03-0.21 deg; frame 122 3.4 cm / 1.5 deg."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.geometry import se3
    from iglnav_geo.render import pose_refine_photometric

    ds = open_dataset(shared_path("7scenes-redkitchen"))
    cam = ds.camera.scaled(SCALE)
    report = []
    for i, xi in zip(HELD_OUT, perturbations(len(HELD_OUT))):
        lo = max(0, (i // 5 - 3) * 5)
        frames = [ds[j] for j in range(lo, min(300, lo + 35), 5)]
        assert all(f.index != i for f in frames)
        g = gaussians_from_frames(frames).to_torch()
        f = ds[i]
        rgb_t, depth_t = downsample(f, cam)
        T, _ = pose_refine_photometric(g, cam, f.T_world_cam @ se3.se3_exp(xi), rgb_t, depth_t)
        dt, dr = se3.pose_error(T, f.T_world_cam)
        report.append((i, dt, float(np.degrees(dr))))
    print(report)
    ok = [dt <= 0.01 and dr <= 0.5 for _, dt, dr in report]
    assert sum(ok) >= 8, report


def _median_plane_residual(g, frame, T):
    """Median |point-to-plane distance| (m) of ``frame``'s depth, placed at pose ``T``, to the Gaussians' discs
    (nearest centre within 5 cm, its normal = shortest axis)."""
    from scipy.spatial import cKDTree

    from iglnav_geo.geometry.se3 import quat_to_rot

    mu = np.asarray(g.means, dtype=np.float64)
    q = np.asarray(g.quats, dtype=np.float64)[:, [1, 2, 3, 0]]                # wxyz -> TUM order xyzw
    normals = quat_to_rot(q)[:, :, 2]                                          # the discs' local z
    pts = frame.camera.backproject_depth(frame.depth)[frame.depth > 0][::7]
    pw = pts @ T[:3, :3].T + T[:3, 3]
    d, j = cKDTree(mu).query(pw, distance_upper_bound=0.05)
    m = np.isfinite(d)
    return float(np.median(np.abs(np.einsum("ij,ij->i", pw[m] - mu[j[m]], normals[j[m]])))), float(m.mean())


@pytest.mark.slow
@pytest.mark.shared_data
def test_7scenes_ground_truth_is_inconsistent_across_the_sequence():
    """Why the whole-map criterion above fails: a held-out frame's depth, placed at its ground-truth pose, fits the
    surfaces of the map frames near it in time (within 15 frames) to 3-4 mm, but those of map frames more than 60
    frames away only to 9-11 mm, on surfaces both see (measured on frames 62 and 152: 3.0 / 9.5 mm and
    3.7 / 10.7 mm; registering the frame to the far map moves it 2.8-4.4 cm and 0.9-1.8 deg). The KinectFusion
    poses drift against each other by about a centimetre over the 300 frames, so no single map of all of them can
    agree with every ground-truth pose to 1 cm."""
    from iglnav_geo.data import open_dataset

    ds = open_dataset(shared_path("7scenes-redkitchen"))
    for i in (62, 152):
        f = ds[i]
        near = gaussians_from_frames([ds[k] for k in MAP_FRAMES if abs(k - i) <= 15])
        far = gaussians_from_frames([ds[k] for k in MAP_FRAMES if abs(k - i) > 60])
        r_near, ov_near = _median_plane_residual(near, f, f.T_world_cam)
        r_far, ov_far = _median_plane_residual(far, f, f.T_world_cam)
        print(i, f"near {1000 * r_near:.1f} mm (overlap {ov_near:.2f}), far {1000 * r_far:.1f} mm ({ov_far:.2f})")
        assert ov_near > 0.9 and ov_far > 0.5           # the far frames see much of the same surfaces
        assert r_near < 0.005 and r_far > 0.007 and r_far > 2 * r_near
