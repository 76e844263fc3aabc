"""7-Scenes colour registered to depth through the colour calibration, colour photos as goals with their
own camera and pose, the SfM pseudo ground truth aligned by a Umeyama similarity, bad calibration / pseudo ground
truth files. Tuned on 7scenes-redkitchen (0..299); the figures asserted hold on both shared segments."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.data import open_dataset
from iglnav_geo.data.calibration import (calibration_from_dict, edge_distance, load_calibration,
                                         sevenscenes_default, SEVENSCENES)
from iglnav_geo.data.pseudo_gt import read_sfm_poses, sfm_depth_poses, trajectory_agreement
from iglnav_geo.errors import DataError, PoseError
from iglnav_geo.geometry import se3

SEGMENTS = ("7scenes-redkitchen", "7scenes-redkitchen-300-499")


@pytest.mark.shared_data
@pytest.mark.parametrize("segment", SEGMENTS)
def test_registered_depth_edges_meet_colour_edges(segment):
    """Depth discontinuities within 2 px (median) of colour edges with the default registration; the raw pairing
    misses by far more (measured 5.0 px on both segments; registered 1.0 px)."""
    ds = open_dataset(shared_path(segment))
    raw = open_dataset(shared_path(segment), registration="none")
    assert ds.meta["registration"]["model"] == "colour_to_depth"
    reg, naive = [], []
    for i in range(0, len(ds), 25):
        f, r = ds[i], raw[i]
        reg.append(edge_distance(f.rgb, f.depth))
        naive.append(edge_distance(r.rgb, r.depth))
    print(segment, "median edge distance px: registered", np.nanmedian(reg), "none", np.nanmedian(naive))
    assert np.nanmedian(reg) <= 2.0
    assert np.nanmedian(naive) >= 4.0 and np.nanmedian(naive) > 2.5 * np.nanmedian(reg)


@pytest.mark.shared_data
def test_depth_to_colour_frames_are_the_colour_camera():
    ds = open_dataset(shared_path("7scenes-redkitchen"), registration="depth_to_colour")
    kf = open_dataset(shared_path("7scenes-redkitchen"))
    cal = sevenscenes_default()
    assert ds.camera.fx == 525.5
    f = ds[40]
    np.testing.assert_allclose(f.T_world_cam, kf.poses()[40] @ se3.inverse(cal.T_colour_depth), atol=1e-12)
    # the splatted depth, back-projected at the colour pose, is the same surface as the raw depth
    a = kf[40].points_world()[0]
    b = f.points_world()[0]
    from scipy.spatial import cKDTree

    d, _ = cKDTree(a[::5]).query(b[::25])
    assert np.median(d) < 0.005
    assert edge_distance(f.rgb, f.depth) <= 2.0


@pytest.mark.shared_data
def test_goal_image_is_the_colour_photo_with_its_camera_and_pose():
    import cv2

    ds = open_dataset(shared_path("7scenes-redkitchen-300-499"))
    goal, T = ds.goal_image(10, depth=True)
    cal = sevenscenes_default()
    assert goal.camera.fx == 525.5 and goal.camera.cx == 320.0 and goal.name.endswith("frame-000010")
    photo = cv2.cvtColor(cv2.imread(str(ds.records[10].color)), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(goal.rgb, photo)               # the raw photo, not resampled
    np.testing.assert_allclose(T, ds.poses()[10] @ se3.inverse(cal.T_colour_depth), atol=1e-12)
    # the colour camera sits 2.4 cm to the depth camera's +x (README)
    off = se3.inverse(ds.poses()[10]) @ T
    assert abs(np.linalg.norm(off[:3, 3]) - 0.0247) < 1e-3 and off[0, 3] > 0.02
    assert goal.depth.shape == (480, 640) and (goal.depth > 0).mean() > 0.5


def test_colour_pose_round_trip(rng):
    cal = sevenscenes_default()
    for _ in range(5):
        T = se3.se3_exp(rng.normal(size=6))
        np.testing.assert_allclose(cal.depth_pose(cal.colour_pose(T)), T, atol=1e-12)
    d = cal.to_dict()
    back = calibration_from_dict(d, "round trip")
    np.testing.assert_allclose(back.T_colour_depth, cal.T_colour_depth, atol=1e-12)


def _write_sfm(path, keys, T_sfm_colour):
    rows = ["# image qw qx qy qz tx ty tz focal"]
    for (seq, num), T in zip(keys, T_sfm_colour):
        Tcw = se3.inverse(T)
        qx, qy, qz, qw = se3.rot_to_quat(Tcw[:3, :3])
        t = Tcw[:3, 3]
        rows.append(f"{seq}/frame-{num:06d}.color.png {qw:.12f} {qx:.12f} {qy:.12f} {qz:.12f} "
                    f"{t[0]:.12f} {t[1]:.12f} {t[2]:.12f} 525.5")
    path.write_text("\n".join(rows) + "\n")


def test_sfm_conversion_recovers_a_known_similarity(tmp_path, rng):
    """Synthetic: depth-camera poses -> colour poses -> a known Sim(3) into an 'SfM world' -> COLMAP text; reading
    and aligning gives back the depth poses, the scale and a zero residual."""
    cal = sevenscenes_default()
    n = 40
    T_kf = np.stack([se3.make_pose(se3.so3_exp(rng.normal(scale=0.3, size=3)), rng.normal(size=3)) for _ in range(n)])
    R0, t0, s0 = se3.so3_exp(np.array([0.3, -1.2, 0.5])), np.array([2.0, -1.0, 0.5]), 0.37
    T_col = T_kf @ cal.T_depth_colour
    T_sfm = T_col.copy()
    T_sfm[:, :3, :3] = R0 @ T_col[:, :3, :3]
    T_sfm[:, :3, 3] = s0 * T_col[:, :3, 3] @ R0.T + t0
    keys = [("seq-01", 100 + i) for i in range(n)]
    f = tmp_path / "sfm-test.txt"
    _write_sfm(f, keys, T_sfm)
    sfm = read_sfm_poses(f)
    depth, rep = sfm_depth_poses(sfm, [("renumbered", i) for i in range(n)], T_kf, cal, frame_offset=100)
    np.testing.assert_allclose(depth, T_kf, atol=1e-7)
    assert abs(rep["similarity"]["scale"] - 1 / s0) < 1e-7
    assert rep["residual_after_alignment"]["max_m"] < 1e-7
    # names that do not match the sequence: a PoseError naming the file's line
    with pytest.raises(PoseError, match="line 2"):
        sfm_depth_poses(sfm, [("renumbered", i) for i in range(n)], T_kf, cal, frame_offset=0)


@pytest.mark.shared_data
@pytest.mark.parametrize("segment", SEGMENTS)
def test_sfm_and_kinectfusion_agree_after_alignment(segment):
    """The README's 3-5 cm / 1.3-1.7 deg: measured 4.1 cm / 1.58 deg (median; RMSE 4.7 cm / 1.89 deg) on 0..299,
    2.8 cm / 0.64 deg (RMSE 3.5 cm / 1.20 deg) on 300..499; the fitted scale 0.93 / 0.96 (both are metric: a
    short path fixes the scale loosely)."""
    kf = open_dataset(shared_path(segment))
    sf = open_dataset(shared_path(segment), ground_truth="sfm")
    gt = sf.meta["ground_truth"]
    assert gt["source"] == "sfm" and gt["frames_aligned"] == len(kf)
    assert gt["frame_offset"] == (300 if segment.endswith("300-499") else 0)
    assert abs(gt["similarity"]["scale"] - 1.0) < 0.1
    a = trajectory_agreement(sf.poses(), kf.poses())            # depth-camera poses, in the reader's world
    print(segment, json.dumps(a))
    assert 0.02 <= a["median_m"] <= 0.06 and a["max_m"] < 0.11
    assert 0.4 <= a["median_deg"] <= 2.0 and 1.0 <= a["rmse_deg"] <= 2.2 and a["max_deg"] < 4.0
    # neither drifts away: the difference stays of the same size in every quarter of the segment
    d = np.linalg.norm(sf.poses()[:, :3, 3] - kf.poses()[:, :3, 3], axis=1)
    q = [float(np.median(c)) for c in np.array_split(d, 4)]
    print("median difference per quarter (m)", np.round(q, 4))
    assert max(q) < 0.07


def _bad_calibrations():
    def edit(fn):
        d = json.loads(json.dumps(SEVENSCENES))
        fn(d)
        return d

    yield "colour_camera", edit(lambda d: d.pop("colour_camera"))
    yield "depth_to_colour.rotation", edit(lambda d: d["depth_to_colour"].update(rotation=[[1, 0, 0], [0, 2, 0],
                                                                                           [0, 0, 1]]))
    yield "colour_camera.fx", edit(lambda d: d["colour_camera"].update(fx=0))
    yield "depth_to_colour.translation_m", edit(lambda d: d["depth_to_colour"].pop("translation_m"))


@pytest.mark.parametrize("key,d", list(_bad_calibrations()))
def test_bad_calibration_names_the_key(tmp_path, key, d):
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(d))
    with pytest.raises(DataError, match=key.replace(".", r"\.")):
        load_calibration(p)


@pytest.mark.shared_data
def test_cli_bad_calibration_and_size_mismatch(tmp_path, capsys):
    from iglnav_geo.cli import main

    data = str(shared_path("7scenes-redkitchen"))
    bad = tmp_path / "cal.json"
    bad.write_text(json.dumps({k: v for k, v in SEVENSCENES.items() if k != "depth_to_colour"}))
    small = json.loads(json.dumps(SEVENSCENES))
    small["colour_camera"].update(width=320, height=240)
    wrong = tmp_path / "small.json"
    wrong.write_text(json.dumps(small))
    assert main(["info", data, "--calibration", str(bad)]) == 2
    assert main(["info", data, "--calibration", str(wrong)]) == 2
    assert main(["info", data, "--registration", "sideways"]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 3 and "Traceback" not in err
    assert "depth_to_colour" in err and "320x240" in err


@pytest.mark.shared_data
def test_cli_info_reports_registration_and_ground_truth(capsys):
    from iglnav_geo.cli import main

    data = str(shared_path("7scenes-redkitchen-300-499"))
    assert main(["info", data, "--json", "--ground-truth", "sfm"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["registration"]["model"] == "colour_to_depth"
    assert d["registration"]["calibration"]["colour_camera"]["fx"] == 525.5
    assert d["ground_truth"]["source"] == "sfm" and d["ground_truth"]["residual_after_alignment"]["median_m"] < 0.06
    assert main(["info", data, "--registration", "none"]) == 0
    assert "registration: none" in capsys.readouterr().out
    assert main(["info", str(shared_path("replica-office0")), "--registration", "none"]) == 2
    assert "applies to 7-Scenes" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.shared_data
def test_map_colour_registered_beats_unregistered():
    """Same frames, same run (validation segment): every 5th of frames 0..99 mapped, the colour camera rendered at
    its true pose at 3 held-out frames (320x240). Measured: 20.3 vs 16.9 dB median."""
    import cv2
    import torch

    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
    from iglnav_geo.image_metrics import psnr
    from iglnav_geo.render import rasterize

    seg = shared_path("7scenes-redkitchen-300-499")
    out = {}
    for reg in ("none", "colour_to_depth"):
        ds = open_dataset(seg, registration=reg)
        m = GaussianMap(GaussianMapConfig(weights=None))
        for i in range(0, 100, 5):
            m.integrate(ds[i])
        g = m.gaussians()
        ps = []
        for i in (12, 42, 72):
            goal, T = ds.goal_image(i, depth=True)
            cam = goal.camera.scaled(0.5)
            photo = cv2.resize(goal.rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
            mask = cv2.resize(goal.depth, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST) > 0
            with torch.no_grad():
                rgb = rasterize(g, cam, T)[0].clamp(0, 1).numpy()
            ps.append(psnr(rgb, photo, mask))
        out[reg] = float(np.median(ps))
    print(out)
    assert out["colour_to_depth"] > out["none"] + 2.0
