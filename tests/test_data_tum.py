"""TUM RGB-D: association, ground-truth interpolation, depth/5000 on a real TUM frame, image pairs."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.data import open_dataset, read_tum_trajectory, write_tum_trajectory
from iglnav_geo.data.tum import associate, open_image_pair
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def test_associate_jittered_timestamps(rng):
    t_depth = np.arange(50) / 30.0
    t_rgb = t_depth + rng.uniform(-0.012, 0.012, size=50)
    t_rgb = np.delete(t_rgb, [7, 20])  # dropped colour frames
    t_rgb = np.append(t_rgb, [t_depth[20] + 0.05])  # too far to pair
    pairs = associate(t_depth, t_rgb, 0.02)
    assert len(pairs) == 48
    assert all(abs(t_depth[i] - t_rgb[j]) <= 0.02 for i, j in pairs)
    assert 7 not in [i for i, _ in pairs] and 20 not in [i for i, _ in pairs]
    assert len({j for _, j in pairs}) == 48  # one-to-one
    # closest wins when two depth frames compete for one colour frame
    assert associate([0.0, 0.015], [0.01], 0.02) == [(1, 0)]


def _tum_folder(root, rgb_png, depth_png, n, rng, gt=True):
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    t0 = 1305031102.0
    t_depth = t0 + np.arange(n) / 30.0
    t_rgb = t_depth + rng.uniform(-0.01, 0.01, size=n)
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    for i in range(n):
        shutil.copy(rgb_png, root / "rgb" / f"{t_rgb[i]:.6f}.png")
        shutil.copy(depth_png, root / "depth" / f"{t_depth[i]:.6f}.png")
        rgb_lines.append(f"{t_rgb[i]:.6f} rgb/{t_rgb[i]:.6f}.png")
        depth_lines.append(f"{t_depth[i]:.6f} depth/{t_depth[i]:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    t_gt = np.arange(t0 + 1 / 60.0, t0 + n / 30.0, 0.01)  # 100 Hz mocap, starting after the first depth frame
    xi0, xi1 = rng.normal(size=6) * 0.2, rng.normal(size=6) * 0.2
    P = np.stack([se3.se3_exp(xi0 + (t - t0) * xi1) for t in t_gt])
    if gt:
        write_tum_trajectory(root / "groundtruth.txt", t_gt, P)
    return t_depth, t_gt, P


@pytest.mark.shared_data
def test_tum_real_frame_depth_scale_5000(tmp_path, rng):
    import cv2

    c = shared_path("open3d-testdata", "RGBD", "other_formats", "TUM_color.png")
    d = shared_path("open3d-testdata", "RGBD", "other_formats", "TUM_depth.png")
    raw = cv2.imread(str(d), cv2.IMREAD_UNCHANGED)
    t_depth, t_gt, P = _tum_folder(tmp_path / "rgbd_dataset_freiburg1_xyz", c, d, 6, rng)
    ds = open_dataset(tmp_path / "rgbd_dataset_freiburg1_xyz", distortion="none")
    assert ds.format == "tum" and ds.depth_scale == 5000.0
    assert ds.camera == Camera(640, 480, 517.3, 516.5, 318.6, 255.3)  # freiburg1 by the folder name
    assert ds.meta["dropped_frames"] == 1 and len(ds) == 5  # frame 0 precedes the ground truth
    f = ds[0]
    np.testing.assert_array_equal(f.depth, raw.astype(np.float32) / np.float32(5000.0))
    valid = f.depth[f.depth > 0]
    assert 0.3 < np.median(valid) < 4.0  # a real indoor scene in metres: the scale is right
    t_rgb = np.array([r.meta["rgb_timestamp"] for r in ds.records])
    np.testing.assert_allclose([r.meta["depth_timestamp"] for r in ds.records], t_depth[1:])
    np.testing.assert_allclose(ds.timestamps(), t_rgb)  # frames carry the colour camera's time
    assert np.abs(t_rgb - t_depth[1:]).max() <= 0.01
    # ground truth interpolated at the colour timestamps: compare with the generating motion
    for k, t in enumerate(t_rgb):
        j = np.searchsorted(t_gt, t) - 1
        s = (t - t_gt[j]) / (t_gt[j + 1] - t_gt[j])
        np.testing.assert_allclose(ds.poses()[k], se3.interpolate(P[j], P[j + 1], s), atol=1e-6)  # text rounding
    # by default the freiburg1 lens is undistorted at read time into a pinhole camera with no black border
    und = open_dataset(tmp_path / "rgbd_dataset_freiburg1_xyz")
    assert und.meta["lens"]["coefficients"] == [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]
    assert und.camera.fx == pytest.approx(546.75, abs=0.05) and und.camera.fy == pytest.approx(543.09, abs=0.05)
    g = und[0]
    assert g.camera == und.camera and (g.depth > 0).mean() > 0.5
    assert set(np.unique(g.depth)) <= set(np.unique(f.depth))  # nearest sampling: no depth value invented
    keep = open_dataset(tmp_path / "rgbd_dataset_freiburg1_xyz", only_with_poses=False)
    assert len(keep) == 6 and not keep.has_poses and keep.poses() is None


@pytest.mark.shared_data
def test_tum_image_pair(rng):
    c = shared_path("open3d-testdata", "RGBD", "other_formats", "TUM_color.png")
    d = shared_path("open3d-testdata", "RGBD", "other_formats", "TUM_depth.png")
    ds = open_image_pair(c, d)
    assert len(ds) == 1 and ds.format == "pair" and ds.depth_scale == 5000.0
    f = ds[0]
    assert f.rgb.shape == (480, 640, 3) and f.T_world_cam is None and 0.3 < np.median(f.depth[f.depth > 0]) < 4


def test_tum_trajectory_round_trip(tmp_path, rng):
    t = np.sort(rng.uniform(0, 100, size=20))
    P = np.stack([se3.se3_exp(rng.normal(size=6)) for _ in t])
    write_tum_trajectory(tmp_path / "traj.txt", t, P)
    t2, P2 = read_tum_trajectory(tmp_path / "traj.txt")
    np.testing.assert_allclose(t2, t, atol=1e-6)
    np.testing.assert_allclose(P2, P, atol=1e-7)


def test_tum_synthetic_unknown_camera_and_no_gt(tmp_path, rng):
    import cv2

    rgbp, dp = tmp_path / "c.png", tmp_path / "d.png"
    depth = rng.integers(0, 30000, size=(24, 32)).astype(np.uint16)
    cv2.imwrite(str(rgbp), np.zeros((24, 32, 3), np.uint8))
    cv2.imwrite(str(dp), depth)
    _tum_folder(tmp_path / "seq", rgbp, dp, 3, rng, gt=False)
    ds = open_dataset(tmp_path / "seq")
    assert len(ds) == 3 and not ds.has_poses
    assert ds.camera == Camera(32, 24, 525.0, 525.0, 319.5, 239.5) and "default" in ds.meta["intrinsics"]
    np.testing.assert_array_equal(ds[2].depth, depth.astype(np.float32) / np.float32(5000.0))
    with pytest.raises(Exception, match="rgb.txt"):
        (tmp_path / "seq" / "rgb.txt").write_text("# nothing\n")
        open_dataset(tmp_path / "seq")


def _tiny_tum(root, rng, w=64, h=48, camera=None):
    import cv2

    rgbp, dp = root.parent / f"{root.name}_c.png", root.parent / f"{root.name}_d.png"
    cv2.imwrite(str(rgbp), rng.integers(0, 255, size=(h, w, 3)).astype(np.uint8))
    cv2.imwrite(str(dp), rng.integers(1000, 30000, size=(h, w)).astype(np.uint16))
    _tum_folder(root, rgbp, dp, 3, rng, gt=False)
    if camera is not None:
        (root / "camera.json").write_text(json.dumps(camera))
    return root


def test_camera_json_distortion_list_named_keys_and_override(tmp_path, rng):
    from iglnav_geo.errors import CameraError, ConfigError

    base = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 31.5, "cy": 23.5}
    a = open_dataset(_tiny_tum(tmp_path / "a", rng, camera={**base, "distortion": [0.1, -0.05, 0.001, 0.0, 0.01]}))
    b = open_dataset(_tiny_tum(tmp_path / "b", rng, camera={**base, "k1": 0.1, "k2": -0.05, "p1": 0.001,
                                                               "k3": 0.01}))
    assert a.meta["lens"]["coefficients"] == b.meta["lens"]["coefficients"] == [0.1, -0.05, 0.001, 0.0, 0.01]
    assert a.camera == b.camera != Camera(**base) and a[0].camera == a.camera
    assert a.info()["lens"]["raw_camera"] == base
    same = open_dataset(tmp_path / "a", new_camera="same")
    assert same.camera == Camera(**base) and (same[0].depth == 0).any()  # raw intrinsics: depth-less corners
    off = open_dataset(tmp_path / "a", distortion="none")
    assert off.camera == Camera(**base) and off.undistorter is None and "pinhole" in off.meta["lens"]["model"]
    over = open_dataset(tmp_path / "a", distortion=[0.2, 0, 0, 0])
    assert over.meta["lens"]["coefficients"] == [0.2, 0.0, 0.0, 0.0, 0.0]
    assert over.meta["lens"]["source"] == "the distortion option"
    with pytest.raises(ConfigError, match="distortion"):
        open_dataset(tmp_path / "a", distortion=[0.1, "x"])
    with pytest.raises(ConfigError, match="time_offset"):
        open_dataset(tmp_path / "a", time_offset=float("nan"))
    (tmp_path / "cam.json").write_text(json.dumps({**base, "distortion": [0.1, 0, 0, 0, 0]}))
    with pytest.raises(CameraError, match="lens distortion"):  # a pinhole camera file must not hide one
        Camera.from_json(tmp_path / "cam.json")
    (tmp_path / "cam0.json").write_text(json.dumps({**base, "distortion": [0, 0, 0, 0, 0]}))
    assert Camera.from_json(tmp_path / "cam0.json") == Camera(**base)
    (tmp_path / "both.json").write_text(json.dumps({**base, "distortion": [0.1, 0, 0, 0], "k1": 0.1}))
    with pytest.raises(CameraError, match="both"):
        open_dataset(_tiny_tum(tmp_path / "c", rng, camera=json.loads((tmp_path / "both.json").read_text())))


def test_freiburg_defaults_by_folder_name(tmp_path, rng):
    fr2 = open_dataset(_tiny_tum(tmp_path / "rgbd_dataset_freiburg2_desk", rng, w=640, h=480))
    assert fr2.meta["lens"]["coefficients"] == [0.2312, -0.7849, -0.0033, -0.0001, 0.9172]
    assert fr2.meta["lens"]["raw_camera"]["fx"] == 520.9 and fr2.camera.fx > 520.9
    fr3 = open_dataset(_tiny_tum(tmp_path / "rgbd_dataset_freiburg3_office", rng, w=640, h=480))
    assert fr3.undistorter is None and fr3.camera == Camera(640, 480, 535.4, 539.2, 320.1, 247.6)
    assert "freiburg3" in fr3.meta["lens"]["source"]  # already undistorted: zeros


def test_undistorter_matches_opencv_points_and_keeps_depth_edges(rng):
    import cv2

    from iglnav_geo.geometry.camera import Distortion, Undistorter

    raw = Camera(640, 480, 517.3, 516.5, 318.6, 255.3)
    D = Distortion(0.2624, -0.9531, -0.0054, 0.0026, 1.1633)
    U = Undistorter(raw, D)
    for pd in [(600.0, 60.0), (40.0, 440.0), (320.0, 240.0)]:
        img = np.zeros((480, 640), np.float32)
        img[int(pd[1]), int(pd[0])] = 1.0
        v, u = np.unravel_index(np.argmax(U.depth(img)), img.shape)
        pu = cv2.undistortPoints(np.array([[pd]]), raw.K, D.coefficients, P=U.camera.K).ravel()
        assert abs(u - pu[0]) <= 1.0 and abs(v - pu[1]) <= 1.0
    # two depth layers: nearest sampling gives only the two values, bilinear colour blends
    depth = np.where(np.arange(640)[None, :] < 300, 1.0, 3.0).astype(np.float32).repeat(480, 0)
    out = U.depth(depth)
    assert set(np.unique(out)) <= {0.0, 1.0, 3.0} and (out > 0).all()  # no border with "no_border"
