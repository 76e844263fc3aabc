"""ScanNet export reader on a synthetic export with real-export image sizes (colour 1296x968, depth 640x480)."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.data import open_dataset
from iglnav_geo.errors import PoseError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def _export(root, rng, n=3):
    import cv2

    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True)
    K = np.array([[577.6, 0, 318.9, 0], [0, 578.7, 242.7, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", K)
    poses, depths = [], []
    colour = np.zeros((968, 1296, 3), np.uint8)
    colour[:, 648:] = (255, 0, 0)  # right half red (RGB)
    for i in range(n):
        T = se3.se3_exp(rng.normal(size=6))
        d = rng.integers(0, 8000, size=(480, 640)).astype(np.uint16)
        np.savetxt(root / "pose" / f"{i}.txt", T)
        cv2.imwrite(str(root / "depth" / f"{i}.png"), d)
        cv2.imwrite(str(root / "color" / f"{i}.jpg"), colour[..., ::-1])
        poses.append(T), depths.append(d)
    return poses, depths


def test_scannet_export_round_trip_and_colour_resize(tmp_path, rng):
    poses, depths = _export(tmp_path / "scene0000_00", rng, n=12)  # 10, 11 sort numerically after 9
    ds = open_dataset(tmp_path / "scene0000_00")
    assert ds.format == "scannet" and len(ds) == 12
    assert ds.camera == Camera(640, 480, 577.6, 578.7, 318.9, 242.7)
    assert [r.meta["frame_id"] for r in ds.records] == list(range(12))
    for i in (0, 11):
        f = ds[i]
        np.testing.assert_allclose(f.T_world_cam, poses[i], atol=1e-12)
        np.testing.assert_array_equal(f.depth, depths[i].astype(np.float32) / np.float32(1000.0))
        assert f.rgb.shape == (480, 640, 3) and "1296x968" in f.meta["color_resized"]
        assert f.rgb[:, :310, 0].max() < 30 and f.rgb[:, 330:, 0].min() > 220  # the red half stays on the right


def test_scannet_invalid_pose(tmp_path, rng):
    _export(tmp_path / "s", rng)
    (tmp_path / "s" / "pose" / "1.txt").write_text("\n".join(["-inf -inf -inf -inf"] * 4) + "\n")
    with pytest.raises(PoseError, match="1.txt"):
        open_dataset(tmp_path / "s")
    ds = open_dataset(tmp_path / "s", skip_invalid_poses=True)
    assert len(ds) == 2 and ds.meta["dropped_frames"] == 1
