"""Free-view goals (a photo cropped to 60-70% of its view, resized, its depth re-projected, its own camera):
the goal maker on a synthetic photo, and the whole pipeline (`iglnav localize`, no initial pose) on such goals
made from the shared 7-Scenes frames."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize.types import GoalImage
from iglnav_geo.pipelines.eval_localization import freeview_goal


def _plane_goal():
    """A 640x480 photo whose colour encodes its own pixel coordinates, and the depth of a tilted plane."""
    cam = Camera(640, 480, 525.0, 520.0, 322.0, 243.0)
    v, u = np.mgrid[0:480, 0:640].astype(np.float64)
    rgb = np.stack([u * 255 / 639, v * 255 / 479, np.full_like(u, 128)], -1).astype(np.uint8)
    # plane z = 2 + 0.3 x: along a pixel's ray x = a z with a = (u - cx) / fx, so z = 2 / (1 - 0.3 a)
    a = (u - cam.cx) / cam.fx
    depth = (2.0 / (1.0 - 0.3 * a)).astype(np.float32)
    depth[::7, ::5] = 0.0            # holes
    return GoalImage(rgb, depth, cam, name="plane"), cam


def test_freeview_goal_crops_resizes_and_reprojects_depth():
    goal, cam = _plane_goal()
    for seed in range(4):
        g = freeview_goal(goal, np.random.default_rng(seed))
        c = g.camera
        assert 288 <= c.width <= 400 and g.rgb.shape == (c.height, c.width, 3) and g.depth.shape == (c.height, c.width)
        frac = c.width / (c.fx / cam.fx) / cam.width         # the crop's share of the photo's width
        assert 0.6 - 0.01 <= frac <= 0.7 + 0.01
        assert c.hfov < 0.72 * cam.hfov
        # the crop's pixel (u, v) sees the photo's pixel with the same ray: its colour encodes that pixel
        v, u = np.mgrid[0:c.height, 0:c.width].astype(np.float64)
        pu = (u - c.cx) / c.fx * cam.fx + cam.cx
        pv = (v - c.cy) / c.fy * cam.fy + cam.cy
        assert pu.min() > -1.0 and pu.max() < cam.width and pv.min() > -1.0 and pv.max() < cam.height
        inner = (slice(2, -2), slice(2, -2))
        assert np.abs(g.rgb[..., 0][inner] - pu[inner] * 255 / 639).max() < 3.0
        assert np.abs(g.rgb[..., 1][inner] - pv[inner] * 255 / 479).max() < 3.0
        # the re-projected depth lies on the plane (nearest pixel: within a pixel's slope of it)
        ok = g.depth > 0
        assert ok.mean() > 0.9
        a = (u[ok] - c.cx) / c.fx
        assert np.abs(g.depth[ok] - 2.0 / (1.0 - 0.3 * a)).max() < 0.01
    g2 = freeview_goal(goal, np.random.default_rng(0))
    assert g2.camera == freeview_goal(goal, np.random.default_rng(0)).camera      # seeded
    assert g2.camera != freeview_goal(goal, np.random.default_rng(1)).camera


def _write_goal(folder, goal):
    from iglnav_geo.data.images import write_color, write_depth

    folder.mkdir(parents=True)
    write_color(folder / "goal.png", goal.rgb)
    write_depth(folder / "goal_depth.png", goal.depth)
    goal.camera.to_json(folder / "camera.json")
    return ["--goal-rgb", str(folder / "goal.png"), "--goal-depth", str(folder / "goal_depth.png"),
            "--goal-camera", str(folder / "camera.json")]


@pytest.mark.shared_data
@pytest.mark.slow
def test_localize_finds_freeview_goals_without_an_initial_pose(shared_data, tmp_path, capsys):
    """`iglnav map` of 7-Scenes frames 0, 25, .., 275 (each goal 12-13 frames from the nearest), goals cropped
    from the colour photos of frames 37, 112, 187 (KinectFusion colour-camera poses), `iglnav localize` with no
    --init: each within 10 cm / 5 deg."""
    import json

    from iglnav_geo.cli import main
    from iglnav_geo.data import open_dataset
    from iglnav_geo.geometry import se3
    from iglnav_geo.pipelines.eval_localization import EvalConfig, recorded_goal

    data = shared_data / "7scenes-redkitchen"
    rc = main(["map", str(data), "--frames", "0:300:25", "--voxel", "0.01", "--stride", "2", "--out",
               str(tmp_path / "map"), "--quiet"])
    assert rc == 0, capsys.readouterr().err
    ds = open_dataset(data)
    errors = []
    for i in (37, 112, 187):
        goal, T = recorded_goal(ds, i, EvalConfig(goal_source="freeview"))
        args = _write_goal(tmp_path / f"g{i}", goal)
        out = tmp_path / f"g{i}" / "pose.json"
        rc = main(["localize", str(tmp_path / "map"), *args, "--out", str(out)])
        assert rc == 0, capsys.readouterr().err
        res = json.loads(out.read_text())
        assert res["init"] == "coarse" and res["candidates_tried"]
        dt, dr = se3.pose_error(np.array(res["T_world_cam"]), T) if res["status"] == "localized" else (1e9, 1e9)
        errors.append((i, round(100 * dt, 1), round(float(np.degrees(dr)), 1)))
    assert all(t <= 10.0 and r <= 5.0 for _, t, r in errors), errors
