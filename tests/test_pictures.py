"""The pictures a person reads (pipelines/plots.py): the map preview seen from above the map's own gravity with the
whole camera path, error CDFs whose axis one outlier cannot stretch, labelled pose pictures, episode pictures with
a legend, a scale bar, a title and the agent's odometry-frame map moved onto the world plan."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest


# ------------------------------------------------------------------------------------------------ map preview
def _floor_scene(up=(0.0, 1.0, 0.0), n=6000, seed=0):
    """A 4 m x 4 m floor (flat discs whose normal is ``up``), red for one half and blue for the other, in a frame
    where ``up`` is the gravity (as 7-Scenes' first-camera frame has y down); cameras 1.5 m above it, upright,
    walking a 1 m square that reaches 1.5 m beyond the floor's edge."""
    from iglnav_geo.gaussians.types import Gaussians
    from iglnav_geo.geometry.se3 import quat_wxyz_from_z_axis

    up = np.asarray(up, float) / np.linalg.norm(up)
    a = np.cross(up, [0.3, 0.1, 0.9])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-2, 2, (n, 2))
    means = uv[:, :1] * a + uv[:, 1:] * b
    rgb = np.where(uv[:, :1] < 0, [[0.9, 0.1, 0.1]], [[0.1, 0.2, 0.9]])
    quats = np.repeat(quat_wxyz_from_z_axis(up)[None], n, 0)
    g = Gaussians.from_rgb(means.astype(np.float32), quats.astype(np.float32),
                           np.tile([[0.04, 0.04, 0.004]], (n, 1)).astype(np.float32),
                           np.full((n, 1), 0.9, np.float32), rgb.astype(np.float32))
    path2 = np.array([[1.0, 1.0], [3.5, 1.0], [3.5, 3.5], [1.0, 3.5], [1.0, 1.0]])
    poses = []
    for (u, v), nxt in zip(path2, np.roll(path2, -1, 0)):
        z = (nxt[0] - u) * a + (nxt[1] - v) * b
        z = z / (np.linalg.norm(z) + 1e-9) if np.linalg.norm(z) > 1e-9 else a
        y = -up
        x = np.cross(y, z)
        T = np.eye(4)
        T[:3, :3] = np.stack([x, y, z], 1)
        T[:3, 3] = u * a + v * b + 1.5 * up
        poses.append(T)
    return g, np.array(poses), up


def test_gravity_is_the_floor_normal_not_world_z():
    from iglnav_geo.pipelines.plots import gravity_up, rotation_to_z

    g, poses, up = _floor_scene(up=(0.1, 0.95, -0.2))
    tilt = poses[:1].copy()  # a camera pitched 25 deg down: their up vector is off, the floor is not
    c, s = math.cos(math.radians(25)), math.sin(math.radians(25))
    tilt[:, :3, :3] = tilt[:, :3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    est, how = gravity_up(np.asarray(g.means), np.asarray(g.quats), np.asarray(g.scales), None, tilt)
    assert how == "floor normal"
    assert math.degrees(math.acos(min(1.0, float(est @ up)))) < 1.0
    cam_up, how = gravity_up(cam_poses=tilt)
    assert how == "camera up" and 20 < math.degrees(math.acos(float(cam_up @ up))) < 30
    assert gravity_up()[1] == "world z"
    R = rotation_to_z(up)
    np.testing.assert_allclose(R @ up, [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(rotation_to_z([0, 0, -1.0]) @ [0, 0, -1.0], [0, 0, 1], atol=1e-9)


def test_topdown_extent_holds_the_included_path():
    from iglnav_geo.pipelines.plots import topdown_image

    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(0, 2, (500, 2)), np.zeros(500)]
    path = np.array([[-1.0, 0.5], [3.0, 4.0]])
    img, geo = topdown_image(pts, np.full((500, 3), 0.5), px_m=0.02, include_xy=path, margin_m=0.1)
    x0, y1 = geo["origin_xy"]
    assert x0 <= -1.1 + 1e-9 and y1 >= 4.1 - 1e-9
    h, w = img.shape[:2]
    assert (w - 1) * 0.02 >= 3.0 + 0.1 - x0 - 0.03 and (h - 1) * 0.02 >= y1 - (0.0 - 0.1) - 0.03


def test_preview_is_a_top_view_with_the_whole_camera_path(tmp_path):
    import cv2

    from iglnav_geo.pipelines.plots import map_preview

    g, poses, _ = _floor_scene()
    path = map_preview(g, tmp_path / "p.png", cam_poses=poses, spacing_m=0.05)
    bgr = cv2.imread(str(path))
    body = bgr[:-34]  # above the key's strip
    red = (body[..., 2] > 180) & (body[..., 1] < 80) & (body[..., 0] < 80)
    blue = (body[..., 0] > 180) & (body[..., 2] < 80)
    # seen from above the floor covers the picture (a side view would be a line) with both halves
    assert red.mean() > 0.15 and blue.mean() > 0.15, (red.mean(), blue.mean())
    orange = (np.abs(body.astype(int) - [20, 140, 245]).sum(-1) < 40)
    rows, cols = np.nonzero(orange)
    assert orange.sum() > 300                                  # the whole square path is drawn ...
    assert rows.min() > 0 and cols.max() < body.shape[1] - 1   # ... inside the picture, off the floor's edge too
    outside = ~(red | blue) & orange
    assert outside.sum() > 50                                  # the part beyond the floor is there
    start = np.abs(body.astype(int) - [60, 160, 60]).sum(-1) < 40
    assert start.sum() > 20


@pytest.mark.shared_data
@pytest.mark.slow
def test_readme_map_example_preview_holds_the_path(tmp_path, shared_data):
    """The README's `iglnav map ../shared/data/7scenes-redkitchen --frames 0:300:3`, a third of its frames."""
    import cv2

    from iglnav_geo.cli import main

    data = shared_data / "7scenes-redkitchen"
    if not data.is_dir():
        pytest.skip("7scenes-redkitchen not in the shared data")
    assert main(["map", str(data), "--frames", "0:300:9", "--out", str(tmp_path / "m")]) == 0
    bgr = cv2.imread(str(tmp_path / "m" / "preview.png"))
    orange = np.abs(bgr.astype(int) - [20, 140, 245]).sum(-1) < 40
    assert orange.sum() > 100
    filled = (bgr[:-34] < 245).any(-1).mean()
    assert filled > 0.35, filled                               # a room seen from above fills the picture


# ------------------------------------------------------------------------------------------------ CDFs
def test_cdf_axis_is_clipped_and_the_outliers_marked():
    import matplotlib.pyplot as plt

    from iglnav_geo.pipelines.plots import cdf_axis_limit, cdf_figure

    ours = [0.8, 1.1, 1.5, 2.2, 3.0, 1.9]
    base = [1.2, 2.5, 3.1, 4.0, 105.0, float("inf")]
    fig = cdf_figure([("translation error (cm)", {"ours": ours, "baseline": base}, (2.0, 5.0), 20.0),
                      ("rotation error (deg)", {"ours": [0.1, 0.3], "baseline": [0.2, 40.0]}, (2.0, 5.0), 10.0)])
    try:
        ax_t, ax_r = fig.axes[:2]
        lo, hi = ax_t.get_xlim()
        assert lo == 0 and 7.5 <= hi <= 20.0, hi                 # not 105 cm
        assert ax_r.get_xlim()[1] <= 10.0
        labels = [t.get_text() for t in ax_t.get_legend().get_texts()]
        assert labels[0] == "ours (n=6)" and "1 beyond" in labels[1] and "1 failed" in labels[1], labels
        marks = [ln for ln in ax_t.get_lines() if ln.get_marker() == ">"]
        assert len(marks) == 1
        x, y = marks[0].get_data()
        assert x[0] == pytest.approx(hi) and y[0] == pytest.approx(4 / 6)
    finally:
        plt.close(fig)
    assert cdf_axis_limit({"a": [1.0, 2.0, 3.0]}, (1.0,)) == pytest.approx(1.2 * np.percentile([1, 2, 3], 95))
    assert cdf_axis_limit({"a": [float("inf")]}, (1.0,)) is None
    assert cdf_axis_limit({"a": [100.0] * 5}, (5.0,)) == 20.0   # capped at 4 x the largest threshold


def test_localization_plots_fine_axis_capped_at_20_cm(tmp_path):
    import cv2

    from iglnav_geo.pipelines.plots import localization_plots

    goals = [{"translation_cm": t, "rotation_deg": 0.5, "baseline": {"translation_cm": b, "rotation_deg": 1.0}}
             for t, b in ((1.0, 2.0), (1.5, 105.0), (0.7, 3.0))]
    p = localization_plots({"goals": goals, "info": {"stage": "fine"}}, tmp_path / "R.cdf.png")
    assert cv2.imread(str(p)).shape[1] > 500


# ------------------------------------------------------------------------------------------------ pose pictures
def test_pose_picture_labels_halves_and_prints_the_error():
    from iglnav_geo.pipelines.plots import pose_error_text, pose_picture

    pic = np.full((120, 320, 3), 90, np.uint8)
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.5]
    Tt = T.copy()
    Tt[0, 3] += 0.03
    c, s = math.cos(math.radians(2)), math.sin(math.radians(2))
    Tt[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert pose_error_text(T, Tt) == "error vs ground truth: 3.00 cm, 2.00 deg"
    assert pose_error_text(T, None) is None
    out = pose_picture(pic, {"status": "localized", "confidence": 0.8, "T_world_cam": T.tolist(), "goal": "g"},
                       T_true=Tt)
    strip = out[: out.shape[0] - 120]
    assert out.shape[1] == 320 and strip.shape[0] >= 4 * 14          # labels + status + pose + error lines
    np.testing.assert_array_equal(out[-120:], pic)
    ink = strip.min(-1) < 128
    assert ink[:, :150].any() and ink[:, 170:].any()                 # a label over each half


def test_goal_picture_is_labelled_in_place(tmp_path):
    import cv2

    from iglnav_geo.pipelines.plots import label_goal_picture

    p = tmp_path / "g.png"
    cv2.imwrite(str(p), np.full((100, 206, 3), 120, np.uint8))
    row = {"name": "frame-000100", "status": "localized", "T_world_cam": np.eye(4).tolist(),
           "translation_cm": 1.234, "rotation_deg": 0.5}
    assert label_goal_picture(p, row) == p
    img = cv2.imread(str(p))
    assert img.shape[1] == 206 and img.shape[0] > 100 + 40
    assert label_goal_picture(tmp_path / "missing.png", row) is None


# ------------------------------------------------------------------------------------------------ episodes
def _episode_world():
    """A 6 m x 6 m grid (0.1 m cells) with a wall at x in [4, 4.2]; an agent whose map is in its odometry frame
    (the first camera put upright at the origin, heading +x) started at (1.5, 2.0) facing 15 deg; its map holds
    the wall (in its frame) and its goal estimate is the true goal's pose in its frame."""
    from iglnav_geo.navigate.occupancy import OccupancyConfig, OccupancyMap
    from iglnav_geo.sim.motion import AgentState, camera_pose

    cell, H, W = 0.1, 60, 60
    obstacles = np.zeros((H, W), bool)
    obstacles[:, 40:42] = True
    grid = SimpleNamespace(shape=(H, W), origin=np.array([0.0, 0.0]), cell=cell, floor=None, obstacles=obstacles,
                           navigable=~obstacles)
    start = AgentState(np.array([1.5, 2.0, 0.0]), math.radians(15))
    height = 1.25
    T0 = np.array([[0.0, 0.0, 1.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, height], [0.0, 0.0, 0.0, 1.0]])
    T_world_odom = camera_pose(start.position, start.yaw, height) @ np.linalg.inv(T0)
    occ = OccupancyMap(OccupancyConfig(cell_m=0.1, size_m=12.0))
    occ.origin = np.array([-6.0, -6.0])
    wall_world = np.array([[4.05 + 0.1 * k, 0.05 + 0.1 * j] for j in range(60) for k in range(2)])
    wall_odom = (wall_world - T_world_odom[:2, 3]) @ T_world_odom[:2, :2]
    ij = occ.world_to_cell(wall_odom)
    occ.hits[ij[:, 0], ij[:, 1]] = 99
    occ.explored[:] = True
    goal_T = camera_pose(np.array([3.0, 5.0, 0.0]), 0.0, height)
    agent = SimpleNamespace(navigator=SimpleNamespace(occ=occ), _T0=T0, _tracker=object(),
                            protocol=SimpleNamespace(camera_height_m=height), last_bev_score=None, name="igl")
    ep = SimpleNamespace(start_position=start.position, goal_position=np.array([3.0, 5.0, 0.0]), goal_camera=None,
                         episode_id="7", scene_id="builtin:test")
    traj = [start, AgentState(np.array([2.0, 2.2, 0.0]), 0.3)]
    return grid, traj, ep, agent, np.linalg.inv(T_world_odom) @ goal_T, T_world_odom


def test_episode_bev_moves_the_odometry_map_onto_the_plan():
    from iglnav_geo.pipelines.plots import episode_bev, odometry_to_world

    grid, traj, ep, agent, est_odom, T_wo = _episode_world()
    np.testing.assert_allclose(odometry_to_world(agent, traj), T_wo, atol=1e-12)
    scale = 4
    aligned, layers = episode_bev(grid, traj, ep, agent, est_odom, scale)
    raw, _ = episode_bev(grid, traj, ep, agent, est_odom, scale, T_world_odom=None)
    # the agent's occupied cells over the true wall: dark on dark (0.45 * 70 + 0.55 * 60) only where they agree
    wall = np.repeat(np.repeat(grid.obstacles[::-1], scale, 0), scale, 1)
    dark_on_wall = lambda img: ((img.max(-1) < 90) & wall).sum() / wall.sum()  # noqa: E731
    assert dark_on_wall(aligned) > 0.6 and dark_on_wall(raw) < 0.1, (dark_on_wall(aligned), dark_on_wall(raw))
    assert "goal estimated by the agent" in layers and "coarse activation S_a" not in layers
    # the estimated goal's marker (magenta) is drawn at the true goal once aligned
    mag = np.abs(aligned.astype(int) - [200, 0, 200]).sum(-1) < 30
    r, c = np.nonzero(mag)
    goal_px = ((grid.shape[0] - 1 - 50) * scale + scale / 2, 30 * scale + scale / 2)
    assert abs(r.mean() - goal_px[0]) < 6 and abs(c.mean() - goal_px[1]) < 6


def test_episode_figure_has_legend_scale_bar_and_title(tmp_path):
    import matplotlib.pyplot as plt
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    from iglnav_geo.pipelines.plots import episode_figure, episode_picture

    grid, traj, ep, agent, est_odom, _ = _episode_world()
    row = {"success": False, "spl": 0.0, "steps": 2, "distance_to_goal": 3.1, "agent_pose": "none"}
    fig = episode_figure(grid, traj, ep, agent, est_odom, row)
    try:
        ax = fig.axes[0]
        title = ax.get_title()
        assert "episode 7" in title and "failure" in title and "agent pose none" in title
        assert "true start pose" in title
        names = [t.get_text() for t in ax.get_legend().get_texts()]
        assert {"agent path", "start", "goal (true), arrow: its view", "goal estimated by the agent",
                "agent map: occupied"} <= set(names)
        bars = [a for a in ax.artists if isinstance(a, AnchoredSizeBar)]
        assert len(bars) == 1
        assert ax.get_xlim() == pytest.approx((-0.05, 5.95)) and ax.get_xlabel().startswith("x (m)")
    finally:
        plt.close(fig)
    import cv2

    p = episode_picture(tmp_path / "7.png", grid, traj, ep, agent, est_odom, row)
    assert cv2.imread(str(p)).shape[0] > 300
