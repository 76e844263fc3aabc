"""What a new user hit: tracebacks, silent data loss on --resume, frame shifts, lost frames fused, options
that did nothing, leftovers, file modes. Bad input: exit code 2, one stderr line `error: ...`, nothing written."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from conftest import shared_path
from iglnav_geo.cli import main
from iglnav_geo.geometry import se3
from test_bad_input import _seven


def _tree(root: Path) -> dict:
    """Every file and folder under ``root`` with its size and mtime (a snapshot to compare)."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.stat()
        out[str(p.relative_to(root))] = (p.is_dir(), st.st_size, st.st_mtime_ns)
    return out


def bad(capsys, root: Path, *args) -> str:
    """Run ``iglnav ARGS``: exit 2, one line ``error: ...``, no traceback, and nothing under ``root`` changed."""
    before = _tree(root)
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2, (rc, cap.out, cap.err)
    assert len(lines) == 1 and lines[0].startswith("error: "), cap.err
    assert "Traceback" not in cap.err + cap.out
    assert _tree(root) == before, "something was written"
    return lines[0]


def ok(capsys, *args) -> str:
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    return cap.out


@pytest.fixture
def seven(tmp_path):
    return _seven(tmp_path / "ds", n=3)


@pytest.fixture
def small_map(tmp_path, seven, capsys):
    ok(capsys, "map", seven, "--frames", "0:2", "--out", tmp_path / "m", "--stride", "8")
    return tmp_path / "m"


# ---------------------------------------------------------------------------------------------------- 1
def test_1_garbage_weights_one_line_before_any_work(tmp_path, seven, capsys):
    (tmp_path / "garbage.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    line = bad(capsys, tmp_path, "map", seven, "--weights", tmp_path / "garbage.ply", "--out", tmp_path / "o")
    assert "not a torch weights file" in line and "garbage.ply" in line and "expected" in line
    line = bad(capsys, tmp_path, "map", seven, "--weights", tmp_path / "nope.pt", "--out", tmp_path / "o")
    assert "weights file not found" in line


def test_1_library_raises_data_error_for_non_weights(tmp_path):
    import torch

    from iglnav_geo.errors import DataError
    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor

    torch.save({"something": 1}, tmp_path / "other.pt")
    with pytest.raises(DataError, match="not a predictor checkpoint"):
        GaussianPredictor.load(tmp_path / "other.pt")


# ---------------------------------------------------------------------------------------------------- 2
def test_2_output_paths_checked_before_work(tmp_path, seven, capsys):
    f = tmp_path / "some_file.txt"
    f.write_text("keep me\n")
    assert "existing file" in bad(capsys, tmp_path, "map", seven, "--out", f)
    assert "existing file" in bad(capsys, tmp_path, "demo", "--out", f)
    assert "parent" in bad(capsys, tmp_path, "map", seven, "--out", f / "sub")
    assert f.read_text() == "keep me\n"


# ---------------------------------------------------------------------------------------------------- 3, 4, 5
def _render_args(tmp_path, small_map, cam: dict):
    (tmp_path / "cam.json").write_text(json.dumps(cam))
    return ["render", small_map, "--frame", "0", "--camera", tmp_path / "cam.json", "--out", tmp_path / "v.png"]


CAM = {"width": 64, "height": 48, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0}


def test_3_gsplat_missing_is_one_line(tmp_path, small_map, capsys):
    from iglnav_geo.render.gsplat_backend import available

    if available():
        pytest.skip("gsplat and CUDA are present here")
    args = _render_args(tmp_path, small_map, CAM) + ["--backend", "gsplat", "--depth-mode", "centre"]
    line = bad(capsys, tmp_path, *args)
    assert "gsplat" in line and "--backend" in line


def test_4_huge_camera_is_refused_with_the_bound(tmp_path, small_map, capsys):
    args = _render_args(tmp_path, small_map, {**CAM, "width": 100000, "height": 100000})
    line = bad(capsys, tmp_path, *args)
    assert "100000 px" in line and "at most 16384 px" in line
    args = _render_args(tmp_path, small_map, {**CAM, "width": 16000, "height": 16000})
    assert "at most 40 Mpx" in bad(capsys, tmp_path, *args)


def test_5_string_focal_is_refused_naming_the_key(tmp_path, small_map, capsys):
    line = bad(capsys, tmp_path, *_render_args(tmp_path, small_map, {**CAM, "fx": "585"}))
    assert "field 'fx'" in line and "'585'" in line and "not a string" in line


# ---------------------------------------------------------------------------------------------------- 6
def _replica(root: Path, n=2, w=64, h=48):
    import cv2

    (root / "results").mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(root / "results" / f"depth{i:06d}.png"), np.full((h, w), 9000, np.uint16))
        cv2.imwrite(str(root / "results" / f"frame{i:06d}.jpg"), np.full((h, w, 3), 128, np.uint8))
    np.savetxt(root / "traj.txt", np.stack([se3.se3_exp(np.full(6, 0.05 * i)).ravel() for i in range(n)]))
    (root / "cam_params.json").write_text(json.dumps(
        {"camera": {"w": w, "h": h, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0, "scale": 6553.5}}))
    return root


def test_6_resume_mismatch_is_refused(tmp_path, seven, small_map, capsys):
    out = tmp_path / "x"
    line = bad(capsys, tmp_path, "map", seven, "--frames", "2:3", "--resume", small_map, "--voxel", "0.05",
               "--out", out)
    assert "voxel size" in line and "0.02" in line and "0.05" in line and "config.json" in line
    line = bad(capsys, tmp_path, "map", seven, "--resume", small_map, "--weights", "default", "--out", out)
    assert "predictor weights" in line
    line = bad(capsys, tmp_path, "map", _replica(tmp_path / "rep"), "--resume", small_map, "--out", out)
    assert "7scenes data" in line and "replica data" in line
    other = _seven(tmp_path / "other", n=3)
    line = bad(capsys, tmp_path, "map", other, "--resume", small_map, "--out", out)
    assert "other" in line and "same dataset folder" in line


def test_6_resume_keeps_old_gaussians_and_frames(tmp_path, seven, small_map, capsys):
    from iglnav_geo.data.poses import read_tum_trajectory

    before = json.loads((small_map / "summary.json").read_text())
    ok(capsys, "map", seven, "--frames", "2:3", "--resume", small_map, "--out", tmp_path / "m2", "--json")
    s = json.loads((tmp_path / "m2" / "summary.json").read_text())
    assert s["gaussians_before"] == before["gaussians"] and s["gaussians"] >= before["gaussians"]
    assert s["voxel_size"] == 0.02 and s["stride"] == 8  # the resumed map's settings, not the defaults
    ts, poses = read_tum_trajectory(tmp_path / "m2" / "trajectory.txt")
    np.testing.assert_allclose(ts, np.arange(3) / 30.0, atol=1e-6)  # old frames 0, 1 then the new frame 2
    assert s["frames"] == 1 and s["frames_in_map"] == 3


# ---------------------------------------------------------------------------------------------------- 7
def test_7_missing_depth_file_is_an_error(tmp_path, capsys):
    root = _seven(tmp_path / "s", n=10)
    (root / "frame-000004.depth.png").unlink()
    line = bad(capsys, tmp_path, "info", root, "--check")
    assert "depth image not found" in line and "frame-000004.depth.png" in line


def test_7_a_gap_never_shifts_the_frame_numbers(tmp_path, capsys):
    root = _seven(tmp_path / "s", n=10)
    for suffix in ("depth.png", "color.png", "pose.txt"):  # frame 4 is absent altogether: a gap
        (root / f"frame-000004.{suffix}").unlink()
    d = json.loads(ok(capsys, "info", root, "--check", "--json"))
    assert d["frames"] == 9 and d["checked_frames"] == 9 and d["gaps"] == [[4, 4]] and d["frame_numbers"] == [0, 9]
    assert "gaps: 4" in ok(capsys, "info", root)
    line = bad(capsys, tmp_path, "map", root, "--frames", "4:5", "--out", tmp_path / "m")
    assert "selects no frames" in line and "[[4, 4]]" in line
    ok(capsys, "map", root, "--frames", "5:6", "--out", tmp_path / "m", "--stride", "8")
    from iglnav_geo.data.poses import read_tum_trajectory

    ts, poses = read_tum_trajectory(tmp_path / "m" / "trajectory.txt")
    np.testing.assert_allclose(ts, [5 / 30.0], atol=1e-6)  # frame-000005, not the sixth file
    np.testing.assert_allclose(poses[0], np.loadtxt(root / "frame-000005.pose.txt"), atol=1e-5)


# ---------------------------------------------------------------------------------------------------- 8
@pytest.mark.shared_data
def test_8_frames_odometry_loses_are_skipped_and_counted(tmp_path, capsys):
    """3DMatch frames 0, 1, 2, 116, 422: KISS-ICP loses the two jumps; they are not fused by default."""
    data = shared_path("3dmatch-seq01")
    out = ok(capsys, "map", data, "--poses", "kiss-icp", "--out", tmp_path / "m", "--stride", "8")
    s = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert s["odometry"]["lost"] == 2 and s["skipped_lost"] == 2 and s["skipped_lost_frames"] == [116, 422]
    assert s["frames"] == 3 and "Skipped 2 frame(s) that odometry lost: 116, 422" in out
    assert len(open(tmp_path / "m" / "trajectory.txt").read().splitlines()) == 1 + 3
    ok(capsys, "map", data, "--poses", "kiss-icp", "--keep-lost", "--out", tmp_path / "k", "--stride", "8")
    k = json.loads((tmp_path / "k" / "summary.json").read_text())
    assert k["skipped_lost"] == 0 and k["frames"] == 5


def test_8_keep_lost_needs_odometry(tmp_path, seven, capsys):
    assert "--poses kiss-icp" in bad(capsys, tmp_path, "map", seven, "--keep-lost", "--out", tmp_path / "m")


# ---------------------------------------------------------------------------------------------------- 9
def test_9_options_that_did_nothing_are_refused(tmp_path, seven, capsys):
    line = bad(capsys, tmp_path, "episodes", "builtin:apartment-0", "--up-axis", "q", "--out", tmp_path / "e.json")
    assert "unknown up axis 'q'" in line
    line = bad(capsys, tmp_path, "episodes", "builtin:apartment-0", "--up-axis", "y", "--out", tmp_path / "e.json")
    assert "builtin scene" in line
    (tmp_path / "camera.json").write_text(json.dumps(CAM))
    line = bad(capsys, tmp_path, "odometry", seven, "--config", tmp_path / "camera.json", "--out", tmp_path / "t.txt")
    assert "unknown field" in line and "fx" in line
    line = bad(capsys, tmp_path, "train", "gaussians", "--out", tmp_path / "w.txt")
    assert ".pt" in line


def test_9_train_default_is_a_new_file_under_runs():
    from iglnav_geo.cli.cmd_map import _default_weights_out

    p = Path(_default_weights_out())
    assert p.parts[0] == "runs" and p.suffix == ".pt" and p.name != "gaussian_predictor.pt"


# ---------------------------------------------------------------------------------------------------- 10, 11
def test_10_failed_demo_leaves_no_folder(tmp_path, capsys):
    bad(capsys, tmp_path, "demo", "--scene", "builtin:foo", "--out", tmp_path / "d")
    assert not (tmp_path / "d").exists()


def test_11_odometry_into_a_folder_names_it_and_what_was_expected(tmp_path, seven, capsys):
    (tmp_path / "existing_dir").mkdir()
    line = bad(capsys, tmp_path, "odometry", seven, "--out", tmp_path / "existing_dir")
    assert "existing folder" in line and "existing_dir" in line and "expected a file name" in line
    assert ".tmp" not in line


def test_11_library_writer_refuses_a_folder_without_a_temporary_name(tmp_path):
    from iglnav_geo.errors import DataError
    from iglnav_geo.io_utils import atomic_write_text

    with pytest.raises(DataError, match="existing folder") as e:
        atomic_write_text(tmp_path, "x")
    assert ".tmp" not in str(e.value) and list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------------- 12, 13
@pytest.mark.parametrize("flag", ["--cell", "--z-bin", "--voxel"])
def test_12_zero_sizes_name_the_flag(tmp_path, seven, capsys, flag):
    line = bad(capsys, tmp_path, "map", seven, flag, "0", "--out", tmp_path / "m")
    assert flag in line and "Config(" not in line and "> 0 metres" in line


def test_13_all_zero_gravity(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    (root / "gravity-direction.txt").write_text("0 0 0\n")
    line = bad(capsys, tmp_path, "info", root)
    assert "all zero" in line and "has 3 values" not in line


# ---------------------------------------------------------------------------------------------------- 15
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_15_outputs_get_the_mode_open_would_give(tmp_path, umask, mode):
    from iglnav_geo.io_utils import atomic_write_text

    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        with open(tmp_path / "b.txt", "w") as fh:  # the reference: a plain open()
            fh.write("x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == mode == (tmp_path / "b.txt").stat().st_mode & 0o777


def test_15_rewriting_keeps_an_existing_files_mode(tmp_path):
    from iglnav_geo.io_utils import atomic_write_text

    p = tmp_path / "a.txt"
    p.write_text("old")
    p.chmod(0o640)
    atomic_write_text(p, "new")
    assert p.read_text() == "new" and p.stat().st_mode & 0o777 == 0o640


def test_15_cli_map_outputs_are_not_0600(tmp_path, small_map):
    old = os.umask(0o022)
    os.umask(old)
    expect = 0o666 & ~old
    for name in ("map.ply", "embedding.npz", "trajectory.txt", "summary.json", "config.json", "map_state.npz"):
        assert (small_map / name).stat().st_mode & 0o777 == expect, name


# ---------------------------------------------------------------------------------------------------- 16-20
def test_16_run_robot_oracle_messages_agree(tmp_path, seven, capsys):
    a = bad(capsys, tmp_path, "run-robot", seven, "--agent", "oracle", "--out", tmp_path / "r")
    b = bad(capsys, tmp_path, "run-robot", "sim:builtin:apartment-0", "--agent", "oracle", "--out", tmp_path / "r")
    assert a == b and "privileged" in a and "iglnav navigate" in a
    rc = main(["run-robot", "--help"])
    assert rc == 0 and "iglnav navigate" in capsys.readouterr().out


def test_17_render_frame_and_dataset_pose(tmp_path, capsys):
    seven = _seven(tmp_path / "g", n=2)
    (seven / "gravity-direction.txt").write_text("0 1 0\n")  # the reader rotates this world: map world != dataset's
    small_map = tmp_path / "gm"
    ok(capsys, "map", seven, "--out", small_map, "--stride", "8")
    cam = tmp_path / "cam.json"
    ok(capsys, "info", seven, "--camera-json", cam)
    a = json.loads(ok(capsys, "render", small_map, "--frame", "1", "--camera", cam, "--out", tmp_path / "a.png",
                      "--json"))
    b = json.loads(ok(capsys, "render", small_map, "--pose", seven / "frame-000001.pose.txt", "--pose-frame",
                      "dataset", "--camera", cam, "--out", tmp_path / "b.png", "--json"))
    raw = json.loads(ok(capsys, "render", small_map, "--pose", seven / "frame-000001.pose.txt", "--camera", cam,
                        "--out", tmp_path / "r.png", "--json"))
    assert a["n_visible"] > 0 and a["coverage"] > 0.5 and b["coverage"] == a["coverage"]
    np.testing.assert_allclose(a["T_world_cam"], b["T_world_cam"], atol=1e-5)
    assert np.abs(np.array(raw["T_world_cam"]) - a["T_world_cam"]).max() > 0.1  # the raw pose is another frame
    assert "0 <= N < 2" in bad(capsys, tmp_path, "render", small_map, "--frame", "7", "--camera", cam,
                               "--out", tmp_path / "c.png")
    assert "exactly one" in bad(capsys, tmp_path, "render", small_map, "--camera", cam, "--out", tmp_path / "c.png")


@pytest.mark.shared_data
def test_18_camera_files_the_readers_parse_are_cameras(tmp_path, capsys):
    from iglnav_geo.geometry.camera import Camera

    assert Camera.from_json(shared_path("replica-office0", "cam_params.json")) == Camera(1200, 680, 600, 600,
                                                                                        599.5, 339.5)
    assert Camera.from_json(shared_path("open3d-testdata", "camera_primesense.json")) == Camera(640, 480, 525, 525,
                                                                                               319.5, 239.5)
    ok(capsys, "info", shared_path("7scenes-redkitchen"), "--camera-json", tmp_path / "c.json")
    # the camera of the colour photos (what a photo taken with it needs), the frames' depth camera beside it
    assert json.loads((tmp_path / "c.json").read_text()) == {"width": 640, "height": 480, "fx": 525.5, "fy": 525.5,
                                                             "cx": 320.0, "cy": 240.0}
    assert json.loads((tmp_path / "c.depth.json").read_text()) == {"width": 640, "height": 480, "fx": 585.0,
                                                                   "fy": 585.0, "cx": 320.0, "cy": 240.0}


def test_20_version_and_examples(capsys):
    from iglnav_geo import __version__

    assert main(["--version"]) == 0 and capsys.readouterr().out.strip() == f"iglnav {__version__}"
    for args in (["--help"], ["train", "--help"]):
        assert main(args) == 0 and "Example: iglnav" in capsys.readouterr().out
