"""The shared TUM freiburg1_rpy segment (motion-capture ground truth of the colour camera): the reader's association,
timestamps and lens defaults, undistortion against the real lens, a small SLAM run and one fine localization."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.data import open_dataset
from iglnav_geo.geometry import se3

SEGMENT = "tum-freiburg1-rpy-0-359"


def _list(path):
    out = []
    for line in path.read_text().splitlines():
        s = line.split("#", 1)[0].split()
        if s:
            out.append((float(s[0]), s[1]))
    return out


@pytest.mark.shared_data
def test_reader_association_colour_time_poses_and_freiburg1_lens():
    from iglnav_geo.data.poses import read_tum_trajectory

    path = shared_path(SEGMENT)
    ds = open_dataset(path)
    assert ds.format == "tum" and len(ds) == 357 and ds.meta["dropped_frames"] == 0 and ds.has_poses
    # association: one-to-one, every pair within TUM's 0.02 s, frames carry the colour timestamp
    a = ds.meta["association"]
    assert a["max_difference_s"] == 0.02 and a["frame_timestamp"] == "colour"
    t_rgb = np.array([r.meta["rgb_timestamp"] for r in ds.records])
    t_dep = np.array([r.meta["depth_timestamp"] for r in ds.records])
    assert np.abs(t_rgb - t_dep).max() <= 0.02 and len(set(t_rgb)) == len(set(t_dep)) == 357
    np.testing.assert_array_equal(ds.timestamps(), t_rgb)
    assert -0.02 < a["colour_minus_depth_s"]["median"] < 0.0    # this recording: colour precedes depth
    listed = {t for t, _ in _list(path / "rgb.txt")}
    assert set(t_rgb) <= listed and len(listed) == 360
    # poses: the 100 Hz motion capture interpolated at the colour timestamp (slerp + linear)
    t_gt, P_gt = read_tum_trajectory(path / "groundtruth.txt")
    for k in (0, 100, 356):
        j = np.searchsorted(t_gt, t_rgb[k]) - 1
        s = (t_rgb[k] - t_gt[j]) / (t_gt[j + 1] - t_gt[j])
        np.testing.assert_allclose(ds.records[k].T_world_cam, se3.interpolate(P_gt[j], P_gt[j + 1], s), atol=1e-9)
    shifted = open_dataset(path, time_offset=-0.01)
    assert shifted.meta["time_offset"] == -0.01
    moved = np.linalg.norm(shifted.poses()[:, :3, 3] - ds.poses()[:, :3, 3], axis=1)
    assert 1e-4 < np.median(moved) < 5e-3                       # 10 ms of a camera moving at ~0.1 m/s
    # lens: TUM's freiburg1 coefficients by default, undistorted into a border-free pinhole camera
    lens = ds.meta["lens"]
    assert lens["coefficients"] == [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
    assert lens["raw_camera"] == {"width": 640, "height": 480, "fx": 517.3, "fy": 516.5, "cx": 318.6, "cy": 255.3}
    assert ds.camera.fx == pytest.approx(546.75, abs=0.05) and ds.camera.cy == pytest.approx(251.85, abs=0.05)
    f, raw = ds[10], open_dataset(path, distortion="none")[10]
    assert f.camera == ds.camera and raw.camera.fx == 517.3
    for corner in (f.rgb[:4, :4], f.rgb[:4, -4:], f.rgb[-4:, :4], f.rgb[-4:, -4:]):
        assert corner.mean() > 20                              # no black border
    assert set(np.unique(f.depth)) <= set(np.unique(raw.depth))  # nearest sampling: no depth invented


PAIRS = [(i, i + k) for i in range(0, 340, 40) for k in (5, 15)]


@pytest.mark.shared_data
@pytest.mark.slow
def test_undistortion_brings_projected_depth_onto_the_matching_colour():
    """Each frame's depth at its SIFT keypoints, carried into a frame 5 or 15 later with the motion-capture poses,
    lands nearer the keypoints it matches there when the frames are undistorted (18 pairs; measured: pooled median
    3.65 px undistorted, 4.29 px raw, 12 of the 18 pairs nearer)."""
    from iglnav_geo.data.calibration import matched_reprojection_errors

    path = shared_path(SEGMENT)
    med = {}
    for name, kw in (("undistorted", {}), ("raw", {"distortion": "none"})):
        ds, frames = open_dataset(path, **kw), {}
        get = lambda i: frames.setdefault(i, ds[i])  # noqa: E731
        med[name] = float(np.median(np.concatenate([matched_reprojection_errors(get(a), get(b)) for a, b in PAIRS])))
    assert med["undistorted"] < 4.0 and med["undistorted"] < 0.93 * med["raw"], med


@pytest.mark.shared_data
@pytest.mark.slow
def test_slam_on_the_first_60_frames_against_motion_capture(tmp_path, capsys):
    """``odometry --method slam --frames 0:60`` on the undistorted frames, through the CLI. Measured: ATE 5.12 cm, RPE
    6.40 mm per frame, path 0.43 m against 0.19 m true (a run this short tracks against a young map:
    tests/test_tum_slam.py has the defaults' figures and why)."""
    import json

    from iglnav_geo.cli import main

    rc = main(["odometry", str(shared_path(SEGMENT)), "--method", "slam", "--frames", "0:60",
               "--out", str(tmp_path / "t.txt"), "--json", "--quiet"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    s = json.loads(out.out)
    assert s["frames"] == 60 and abs(s["gt_path_length_m"] - 0.189) < 0.005
    assert s["ate_rmse_m"] < 0.06 and s["rpe_m"] < 0.017
    assert s["path_length_m"] < 4.5 * s["gt_path_length_m"]


@pytest.mark.shared_data
@pytest.mark.slow
def test_fine_localization_of_one_goal_frame_against_a_small_map():
    """Goal frame 275 (its depth, its undistorted camera) against a map of frames 240..309 (every 3rd, none within 10
    frames of the goal), from a start 15.6 cm / 6.7 deg off. Measured: 1.66 cm / 2.29 deg (raw pinhole frames:
    1.82 cm / 2.32 deg)."""
    from iglnav_geo.pipelines import eval_localization as ev

    cfg = ev.EvalConfig(map_frames="240:311:3", goal_frames="275:276:1", exclude_window=10, stage="fine",
                        options={"init": "perturb:0.2m,10deg"})
    res = ev.run_recorded(shared_path(SEGMENT), cfg)
    g = res["goals"][0]
    assert g["frame"] == 275 and g["status"] == "localized", g.get("reason")
    assert g["init_translation_cm"] > 10 and g["init_rotation_deg"] > 5
    assert g["translation_cm"] < 2.5 and g["rotation_deg"] < 3.0
