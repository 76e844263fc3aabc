"""Native format: write_native then open_dataset reads back exactly; atomic writes; dataset conversion."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.data import RGBDFrame, open_dataset, write_native
from iglnav_geo.errors import DataError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def _frames(rng, cam, n=4, poses=True):
    out = []
    for i in range(n):
        depth = np.round(rng.uniform(0.2, 8.0, size=cam.shape) * 1000).astype(np.float32) / 1000  # mm-exact
        depth[rng.random(cam.shape) < 0.1] = 0.0
        rgb = rng.integers(0, 256, size=cam.shape + (3,)).astype(np.uint8)
        T = se3.se3_exp(rng.normal(size=6)) if poses else None
        out.append(RGBDFrame(rgb, depth, cam, T, timestamp=10.0 + i / 15.0, index=i))
    return out


def test_native_round_trip_exact(tmp_path, rng):
    cam = Camera(32, 24, 30.0, 31.0, 15.5, 11.5)
    frames = _frames(rng, cam)
    out = write_native(tmp_path / "seq", iter(frames), cam)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["format"] == "iglnav-native" and meta["version"] == 1 and meta["frames"] == 4 and meta["poses"]
    assert sorted(p.name for p in out.iterdir()) == ["camera.json", "depth", "meta.json", "rgb", "timestamps.txt",
                                                    "trajectory.txt"]
    ds = open_dataset(tmp_path / "seq")
    assert ds.format == "native" and len(ds) == 4 and ds.camera == cam and ds.has_poses
    np.testing.assert_allclose(ds.timestamps(), [f.timestamp for f in frames], atol=1e-6)
    for a, b in zip(frames, ds):
        np.testing.assert_array_equal(b.rgb, a.rgb)
        np.testing.assert_allclose(b.depth, a.depth, atol=1e-6)
        np.testing.assert_array_equal(b.depth == 0, a.depth == 0)
        np.testing.assert_allclose(b.T_world_cam, a.T_world_cam, atol=1e-7)
    # no temporary folders are left beside the output
    assert [p.name for p in tmp_path.iterdir()] == ["seq"]


def test_native_without_poses_and_custom_scale(tmp_path, rng):
    cam = Camera(16, 12, 10.0, 10.0, 7.5, 5.5)
    frames = _frames(rng, cam, n=2, poses=False)
    write_native(tmp_path / "n", frames, cam, depth_scale=4000.0)
    ds = open_dataset(tmp_path / "n", format="native")
    assert not ds.has_poses and ds.depth_scale == 4000.0
    np.testing.assert_allclose(ds[1].depth, frames[1].depth, atol=1.25e-4)
    np.testing.assert_allclose(ds.timestamps(), [10.0, 10.0 + 1 / 15.0], atol=1e-6)


def test_native_refuses_existing_and_failed_write_leaves_nothing(tmp_path, rng):
    cam = Camera(16, 12, 10.0, 10.0, 7.5, 5.5)
    frames = _frames(rng, cam, n=2)
    write_native(tmp_path / "n", frames, cam)
    with pytest.raises(DataError, match="exists"):
        write_native(tmp_path / "n", frames, cam)
    other = Camera(20, 12, 10.0, 10.0, 7.5, 5.5)
    with pytest.raises(DataError, match="camera"):
        write_native(tmp_path / "bad", frames, other)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["n"]
    write_native(tmp_path / "n", frames[:1], cam, overwrite=True)
    assert len(open_dataset(tmp_path / "n")) == 1 and sorted(p.name for p in tmp_path.iterdir()) == ["n"]


@pytest.mark.shared_data
def test_convert_7scenes_to_native(tmp_path):
    ds = open_dataset(shared_path("7scenes-redkitchen"))[0:30:10]
    write_native(tmp_path / "k", ds, ds.camera)
    nat = open_dataset(tmp_path / "k")
    assert len(nat) == 3 and nat.camera == ds.camera
    np.testing.assert_allclose(nat.poses(), ds.poses(), atol=1e-7)
    a, b = ds[2], nat[2]
    np.testing.assert_allclose(b.depth, a.depth, atol=1e-6)
    np.testing.assert_array_equal(b.rgb, a.rgb)
