"""`iglnav localize`: a fine-only run from --init on a synthetic map (pose.json keys, pose.png), and every bad
input as one line `error: ...`, exit 2, no output file."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from _synthetic_room import corner_room, looking_into, render_goal
from iglnav_geo.cli import main


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from iglnav_geo.data.images import write_color, write_depth
    from iglnav_geo.gaussians.ply import save_ply
    from iglnav_geo.geometry import se3
    from iglnav_geo.geometry.camera import Camera

    d = tmp_path_factory.mktemp("loc")
    g = corner_room(0)
    (d / "map").mkdir()
    save_ply(d / "map" / "map.ply", g)
    cam = Camera.from_hfov(320, 240, math.radians(70))
    T = looking_into()
    rgb, depth = render_goal(g, cam, T)
    write_color(d / "goal.png", rgb)
    write_depth(d / "goal_depth.png", depth)
    cam.to_json(d / "cam.json")
    T0 = T @ se3.se3_exp([0.1, -0.05, 0.05, 0.02, -0.03, 0.04])
    (d / "init.txt").write_text("\n".join(" ".join(f"{v:.9f}" for v in row) for row in T0) + "\n")
    return d, T


def _args(d, **over):
    a = {"--goal-rgb": d / "goal.png", "--goal-depth": d / "goal_depth.png", "--goal-camera": d / "cam.json",
         "--init": d / "init.txt", "--out": d / "out" / "pose.json"}
    a.update(over)
    argv = ["localize", str(over.pop("map", d / "map"))]
    for k, v in a.items():
        if k != "map" and v is not None:
            argv += [k, str(v)]
    return argv


def test_localize_cli_from_init_writes_pose_and_picture(scene, capsys):
    from iglnav_geo.geometry import se3

    d, T = scene
    rc = main(_args(d))
    assert rc == 0, capsys.readouterr().err
    res = json.loads((d / "out" / "pose.json").read_text())
    for k in ("status", "reason", "T_world_cam", "confidence", "candidates_tried", "iterations", "timings",
              "coarse", "baseline", "config"):
        assert k in res
    assert res["status"] == "localized" and res["confidence"] > 0.5
    dt, dr = se3.pose_error(np.array(res["T_world_cam"]), T)
    assert dt < 0.005 and math.degrees(dr) < 0.2
    it = res["iterations"][0]
    assert it["matches"] >= it["verified"] >= it["ransac_inliers"] > 0
    if res["dense"] is not None:   # goal depth given: the dense stage's record, and the matching pose before it
        assert {"kept", "reason", "moved_m", "points", "pairs", "seconds"} <= set(res["dense"])
        assert len(res["T_matching"]) == 4
    assert (d / "out" / "pose.png").is_file()
    import cv2

    pic = cv2.imread(str(d / "out" / "pose.png"))
    assert pic.shape[1:] == (640, 3) and pic.shape[0] > 240  # photo | render, under a strip of labels
    assert "localized" in capsys.readouterr().out


def _bad(tmp_path, scene, capsys, expect, **over):
    d, _ = scene
    out = tmp_path / "o" / "pose.json"
    rc = main(_args(d, **{"--out": out, **over}))
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], err
    assert not out.exists() and not out.with_suffix(".png").exists()
    assert not (out.parent.exists() and any(out.parent.iterdir()))


def test_unreadable_and_empty_images(tmp_path, scene, capsys):
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    _bad(tmp_path, scene, capsys, "colour image", **{"--goal-rgb": tmp_path / "empty.png"})
    _bad(tmp_path, scene, capsys, "colour image", **{"--goal-rgb": tmp_path / "junk.png"})
    _bad(tmp_path, scene, capsys, "depth image", **{"--goal-depth": tmp_path / "junk.png"})
    _bad(tmp_path, scene, capsys, "not found", **{"--goal-rgb": tmp_path / "missing.png"})


def test_depth_size_mismatch(tmp_path, scene, capsys):
    from iglnav_geo.data.images import write_depth

    write_depth(tmp_path / "small_depth.png", np.ones((120, 160), np.float32))
    _bad(tmp_path, scene, capsys, "depth", **{"--goal-depth": tmp_path / "small_depth.png"})


def test_bad_camera_json(tmp_path, scene, capsys):
    d, _ = scene
    cam = json.loads((d / "cam.json").read_text())
    (tmp_path / "nofx.json").write_text(json.dumps({k: v for k, v in cam.items() if k != "fx"}))
    (tmp_path / "negf.json").write_text(json.dumps({**cam, "fy": -5.0}))
    (tmp_path / "size.json").write_text(json.dumps({**cam, "width": 640}))
    _bad(tmp_path, scene, capsys, "fx", **{"--goal-camera": tmp_path / "nofx.json"})
    _bad(tmp_path, scene, capsys, "fy", **{"--goal-camera": tmp_path / "negf.json"})
    _bad(tmp_path, scene, capsys, "photo's size", **{"--goal-camera": tmp_path / "size.json"})
    _bad(tmp_path, scene, capsys, "at most one", **{"--goal-hfov": 60})


def test_pose_not_rigid(tmp_path, scene, capsys):
    (tmp_path / "scaled.txt").write_text("2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n")
    (tmp_path / "short.txt").write_text("1 0 0\n")
    _bad(tmp_path, scene, capsys, "orthonormal", **{"--init": tmp_path / "scaled.txt"})
    _bad(tmp_path, scene, capsys, "pose", **{"--init": tmp_path / "short.txt"})


def test_map_dir_without_map_ply(tmp_path, scene, capsys):
    (tmp_path / "nomap").mkdir()
    _bad(tmp_path, scene, capsys, "map.ply", map=tmp_path / "nomap")


def test_localize_takes_a_config_file_and_logs_to_rerun(scene, capsys, tmp_path):
    from iglnav_geo.geometry import se3

    d, T = scene
    cfg = tmp_path / "loc.yaml"
    cfg.write_text("fine:\n  matcher: orb\nmax_candidates: 2\n")
    rrd = tmp_path / "loc.rrd"
    rerun = pytest.importorskip("rerun")  # noqa: F841  (the SDK is the optional extra)
    rc = main(_args(d, **{"--out": tmp_path / "p.json", "--config": cfg, "--rerun": rrd}) + ["--quiet"])
    assert rc == 0, capsys.readouterr().err
    res = json.loads((tmp_path / "p.json").read_text())
    assert res["status"] == "localized" and res["config"]["max_candidates"] == 2
    dt, _ = se3.pose_error(np.array(res["T_world_cam"]), T)
    assert dt < 0.005
    from iglnav_geo.rerun_log import entity_paths

    paths = entity_paths(rrd)
    assert {"/world/map", "/world/goal/camera", "/world/goal/start"} <= paths, paths
    # the saved pose.json is itself a valid --config; a typo in a nested config is named with the file
    assert main(_args(d, **{"--out": tmp_path / "p2.json", "--config": tmp_path / "p.json"})) == 0
    capsys.readouterr()
    cfg.write_text("fine:\n  matchr: orb\n")
    rc = main(_args(d, **{"--out": tmp_path / "p3.json", "--config": cfg}))
    err = capsys.readouterr().err
    assert rc == 2 and "matchr" in err and "loc.yaml" in err and not (tmp_path / "p3.json").exists()
