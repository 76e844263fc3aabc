"""Real data (issue 5 item 5): a geometric Gaussian initialisation from every 5th of 7-Scenes redkitchen frames
0..299, rendered at 10 held-out poses (PSNR, median depth error), and photometric + depth pose refinement from a
10 cm / 5 deg perturbation. 7-Scenes colour and depth are not registered exactly (a few pixels); the Gaussians take
the colour at the depth pixel, so both the map and the query frames carry the same offset."""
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


@pytest.fixture(scope="module")
def whole_map_report():
    """Per held-out frame: render quality at the true pose, and the refinement from a 10 cm / 5 deg perturbation
    and from the true pose itself (computed once for the two tests below)."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.geometry import se3
    from iglnav_geo.render import pose_refine_photometric, rasterize

    ds = open_dataset(shared_path("7scenes-redkitchen"))
    g = gaussians_from_frames([ds[i] for i in MAP_FRAMES]).to_torch()
    cam = ds.camera.scaled(SCALE)
    report = []
    for i, xi in zip(HELD_OUT, perturbations(len(HELD_OUT))):   # 10 cm / 5 deg in random directions
        f = ds[i]
        rgb_t, depth_t = downsample(f, cam)
        T_true = f.T_world_cam
        with torch.no_grad():
            rgb, depth, alpha, _ = rasterize(g, cam, torch.as_tensor(T_true, dtype=torch.float32))
        cover = alpha.numpy() > 0.5
        p = psnr(rgb.clamp(0, 1).numpy()[cover], rgb_t[cover] / 255.0)
        both = cover & (depth_t > 0)
        dep_err = float(np.median(np.abs(depth.numpy()[both] - depth_t[both])))
        T0 = T_true @ se3.se3_exp(xi)
        T, info = pose_refine_photometric(g, cam, T0, rgb_t, depth_t)
        dt, dr = se3.pose_error(T, T_true)
        # the same refinement started at the true pose: where the objective's minimum near the truth lies
        T_fix, _ = pose_refine_photometric(g, cam, T_true, rgb_t, depth_t)
        ft, fr = se3.pose_error(T_fix, T_true)
        bt, br = se3.pose_error(T, T_fix)
        report.append({"frame": i, "psnr_db": p, "coverage": float(cover.mean()), "median_depth_err_m": dep_err,
                       "final_t_m": dt, "final_r_deg": float(np.degrees(dr)), "from_true_t_m": ft,
                       "from_true_r_deg": float(np.degrees(fr)), "to_from_true_t_m": bt,
                       "to_from_true_r_deg": float(np.degrees(br))})
    print(json.dumps(report, indent=1))
    if os.environ.get("IGLNAV_TEST_REPORT"):
        with open(os.environ["IGLNAV_TEST_REPORT"], "w") as fh:
            json.dump(report, fh, indent=1)
    return report


@pytest.mark.slow
@pytest.mark.shared_data
def test_7scenes_render_and_pose_refinement(whole_map_report):
    report = whole_map_report
    assert np.median([r["psnr_db"] for r in report]) > 16.0        # measured 17.3-18.6 dB
    assert np.median([r["median_depth_err_m"] for r in report]) < 0.015   # measured 6.7-15.3 mm, median 8.8 mm
    # the basin: from 10 cm / 5 deg the refinement lands where it lands from the true pose (measured: the same pose
    # to 0.06 mm / 0.003 deg on all 10 with the default stages: ICP, which then ends the refinement)
    basin = [r["to_from_true_t_m"] <= 0.002 and r["to_from_true_r_deg"] <= 0.1 for r in report]
    assert sum(basin) >= 8, report
    # against the ground truth (measured: 0.5-1.5 cm, 0.25-1.0 deg; medians 1.26 cm, 0.38 deg)
    assert all(r["final_t_m"] < 0.025 and r["final_r_deg"] < 1.5 for r in report), report
    assert np.median([r["final_t_m"] for r in report]) < 0.015, report
    assert np.median([r["final_r_deg"] for r in report]) < 0.5, report


@pytest.mark.slow
@pytest.mark.shared_data
@pytest.mark.xfail(strict=True, reason=(
    "issue 5's target, <= 1 cm / 0.5 deg on 8 of 10 against the KinectFusion ground truth of the whole map, is not "
    "met (4 of 10 on the last runs), and not for want of convergence: the minimum the refinement finds from the "
    "true pose itself is as far off. Those ground-truth poses disagree with each other by about 1 cm across the "
    "300 frames (test_7scenes_ground_truth_is_inconsistent_across_the_sequence), so no single map of all of them "
    "fits every one to 1 cm; where the poses agree the target is met (the local-map test below, and the Replica "
    "scan in test_render_replica.py). strict: an unexpected pass fails, so the target cannot go quietly stale."))
def test_7scenes_whole_map_refinement_target(whole_map_report):
    report = whole_map_report
    ok = [r["final_t_m"] <= 0.01 and r["final_r_deg"] <= 0.5 for r in report]
    assert sum(ok) >= 8, ", ".join(
        f"{r['frame']}: {100 * r['final_t_m']:.1f} cm {r['final_r_deg']:.2f} deg (from true "
        f"{100 * r['from_true_t_m']:.1f} cm {r['from_true_r_deg']:.2f} deg)" for r in report)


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

    from iglnav_geo.geometry.se3 import quat_wxyz_to_rot

    mu = np.asarray(g.means, dtype=np.float64)
    normals = quat_wxyz_to_rot(g.quats)[:, :, 2]                               # the discs' local z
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
