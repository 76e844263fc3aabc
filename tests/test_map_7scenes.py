"""The Gaussian map on real 7-Scenes frames: rendered depth at held-out poses, gravity, the `iglnav map` command."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import shared_path

import open3d  # noqa: F401
import torch  # noqa: F401


@pytest.fixture(scope="module")
def kitchen():
    from iglnav_geo.data import open_dataset

    return open_dataset(shared_path("7scenes-redkitchen"))


@pytest.fixture(scope="module")
def kitchen_map(kitchen):
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig

    m = GaussianMap(GaussianMapConfig(weights=None))
    for i in range(0, 300, 6):  # every 6th frame integrated
        m.integrate(kitchen[i])
    return m


@pytest.mark.shared_data
def test_depth_rendered_at_held_out_poses(kitchen, kitchen_map):
    import cv2

    from iglnav_geo.render import rasterize

    g = kitchen_map.gaussians()
    errs, errs_centre = [], []
    for i in (3, 93, 183, 273):  # never integrated
        f = kitchen[i]
        cam = f.camera.scaled(0.5)
        real = cv2.resize(f.depth, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
        _, depth, alpha, _ = rasterize(g, cam, f.T_world_cam)
        depth, alpha = depth.numpy(), alpha.numpy()
        ok = (real > 0) & (alpha > 0.5)
        assert ok.sum() > 0.8 * (real > 0).sum()  # the map covers what the sensor saw
        e = np.abs(depth[ok] - real[ok])
        errs.append(float(np.median(e)))
        assert np.median(e) <= 0.03, f"frame {i}: median depth error {np.median(e):.4f} m"
        _, depth_c, _, _ = rasterize(g, cam, f.T_world_cam, depth_mode="centre")
        errs_centre.append(float(np.median(np.abs(depth_c.numpy()[ok] - real[ok]))))
    print("median depth error (m), surface:", np.round(errs, 4), "centre:", np.round(errs_centre, 4))
    assert np.mean(errs) < 0.03
    assert np.mean(errs) <= np.mean(errs_centre)   # the surface depth is the better one on real data too


@pytest.mark.shared_data
def test_gravity_alignment_on_7scenes(kitchen, kitchen_map):
    from iglnav_geo.data import open_dataset
    from iglnav_geo.gaussians.embedding import estimate_alignment
    from iglnav_geo.gaussians.map import _normals_from_depth

    # the reader already rotates 7-Scenes to z-up with gravity-direction.txt: "auto" keeps the identity
    info = kitchen_map.align_info
    assert info["angle_to_world_down_deg"] < 3.0
    np.testing.assert_array_equal(kitchen_map.T_align, np.eye(4))
    # in the dataset's own world the estimate from one frame matches the shipped gravity direction
    raw = open_dataset(shared_path("7scenes-redkitchen"), gravity_align=False)
    g_true = np.loadtxt(shared_path("7scenes-redkitchen", "gravity-direction.txt"))
    g_true /= np.linalg.norm(g_true)
    f = raw[0]
    g_est, frac = estimate_alignment(_normals_from_depth(f), f.T_world_cam[:3, 1])
    assert np.degrees(np.arccos(np.clip(g_est @ g_true, -1, 1))) < 3.0


@pytest.mark.shared_data
def test_embedding_of_the_kitchen(kitchen_map):
    e = kitchen_map.embedding()
    X, Y, Z, C = e["features"].shape
    assert C == kitchen_map.config.feature_dim and min(X, Y, Z) >= 5
    assert e["counts"].sum() == len(kitchen_map)
    assert (e["counts"] > 0).mean() > 0.05


@pytest.mark.shared_data
def test_cli_map_writes_standard_files(tmp_path):
    from plyfile import PlyData

    from iglnav_geo.cli import main

    data = shared_path("7scenes-redkitchen")
    out = tmp_path / "m"
    assert main(["map", str(data), "--frames", "0:30:3", "--out", str(out), "--weights", "none"]) == 0
    for name in ("map.ply", "embedding.npz", "summary.json", "trajectory.txt"):
        assert (out / name).is_file()
    s = json.loads((out / "summary.json").read_text())
    assert {"frames", "gaussians", "seconds", "seconds_per_frame", "peak_rss_mb"} <= set(s)
    assert s["frames"] == 10 and s["gaussians"] > 1000
    props = [p.name for p in PlyData.read(str(out / "map.ply"))["vertex"].properties]
    assert props[:62] == (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                          + [f"f_rest_{i}" for i in range(45)]  # degree 0, zero bands up to degree 3 for viewers
                          + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    traj = np.loadtxt(out / "trajectory.txt")
    assert traj.shape == (10, 8)
    # resume: continue the saved map with more frames
    assert main(["map", str(data), "--frames", "30:40:3", "--out", str(out / "more"), "--resume", str(out),
                 "--weights", "none"]) == 0
    s2 = json.loads((out / "more" / "summary.json").read_text())
    assert s2["gaussians"] >= s["gaussians"] and s2["gaussians_before"] == s["gaussians"]
    assert np.loadtxt(out / "more" / "trajectory.txt").shape == (14, 8)  # the 10 old frames, then 4 new


@pytest.mark.shared_data
def test_cli_map_bad_input(tmp_path, capsys):
    from iglnav_geo.cli import main

    data = shared_path("7scenes-redkitchen")
    assert main(["map", str(data), "--frames", "400:500", "--out", str(tmp_path / "x")]) == 2
    assert main(["map", str(tmp_path / "missing"), "--out", str(tmp_path / "x")]) == 2
    assert main(["map", str(data), "--out", str(tmp_path / "x"), "--poses", "bogus"]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 3 and "Traceback" not in err


@pytest.mark.shared_data
def test_cli_map_with_kiss_icp_poses_reports_tracking(tmp_path):
    """`--poses kiss-icp`: the map is built from odometry, and the summary says how tracking went (never silent)."""
    from iglnav_geo.cli import main

    data = shared_path("7scenes-redkitchen")
    out = tmp_path / "mk"
    assert main(["map", str(data), "--frames", "0:60:2", "--poses", "kiss-icp", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    odo = s["odometry"]
    assert s["poses"] == "kiss-icp" and odo["method"] == "kiss-icp"
    assert odo["ok"] + odo["degraded"] + odo["lost"] == 30 and odo["tracking"] == "ok"
    assert odo["ate_rmse_m"] < 0.03  # measured 0.8 cm over these 30 frames
    from iglnav_geo.data import read_tum_trajectory

    t, P = read_tum_trajectory(out / "trajectory.txt")
    assert len(P) == 30
