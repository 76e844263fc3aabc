"""Bad input through the CLI (`iglnav info`): exit code 2 and one stderr line `error: ...` naming the file."""
from __future__ import annotations

import json

import numpy as np
import pytest

from iglnav_geo.cli import main
from iglnav_geo.geometry import se3


def _seven(root, n=2, size=(64, 48), colour_size=None):
    import cv2

    root.mkdir(parents=True, exist_ok=True)
    w, h = size
    np.savetxt(root / "camera-intrinsics.txt", np.array([[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]]))
    cw, ch = colour_size or size
    for i in range(n):
        cv2.imwrite(str(root / f"frame-{i:06d}.depth.png"), np.full((h, w), 1200, np.uint16))
        cv2.imwrite(str(root / f"frame-{i:06d}.color.png"), np.zeros((ch, cw, 3), np.uint8))
        np.savetxt(root / f"frame-{i:06d}.pose.txt", se3.se3_exp(np.full(6, 0.1 * i)))
    return root


def run_info(capsys, *args) -> str:
    rc = main(["info", *map(str, args)])
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert rc == 2, (rc, out.out, out.err)
    assert len(lines) == 1 and lines[0].startswith("error:"), out.err
    assert "Traceback" not in out.err + out.out
    return lines[0]


def test_good_folder_passes(tmp_path, capsys):
    root = _seven(tmp_path / "ok")
    assert main(["info", str(root), "--check"]) == 0
    assert capsys.readouterr().err == ""


def test_missing_dataset(tmp_path, capsys):
    line = run_info(capsys, tmp_path / "nope")
    assert "dataset not found" in line and "nope" in line


def test_missing_colour_image(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    (root / "frame-000001.color.png").unlink()
    line = run_info(capsys, root)
    assert "frame-000001.color.png" in line and "not found" in line


def test_missing_image_named_in_tum_list(tmp_path, capsys):
    import cv2

    root = tmp_path / "tum"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    cv2.imwrite(str(root / "depth" / "1.0.png"), np.full((8, 8), 5000, np.uint16))
    (root / "rgb.txt").write_text("1.0 rgb/1.0.png\n")
    (root / "depth.txt").write_text("1.0 depth/1.0.png\n")
    line = run_info(capsys, root)
    assert "rgb/1.0.png" in line and "rgb.txt line 1" in line


@pytest.mark.parametrize("which", ["depth.png", "color.png"])
def test_truncated_image(tmp_path, capsys, which):
    root = _seven(tmp_path / "s")
    f = root / f"frame-000000.{which}"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    line = run_info(capsys, root)
    assert f"frame-000000.{which}" in line and "truncated" in line


def test_truncated_jpeg(tmp_path, capsys):
    import cv2

    root = _seven(tmp_path / "s")
    (root / "frame-000000.color.png").unlink()
    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3)).astype(np.uint8)
    cv2.imwrite(str(root / "frame-000000.color.jpg"), img)
    data = (root / "frame-000000.color.jpg").read_bytes()
    (root / "frame-000000.color.jpg").write_bytes(data[:-300])
    line = run_info(capsys, root)
    assert "frame-000000.color.jpg" in line and "truncated" in line


def test_corrupt_image(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    (root / "frame-000000.depth.png").write_bytes(b"this is not an image at all" * 10)
    line = run_info(capsys, root)
    assert "frame-000000.depth.png" in line and "cannot be decoded" in line


def test_corrupt_later_frame_found_by_check(tmp_path, capsys):
    root = _seven(tmp_path / "s", n=3)
    (root / "frame-000002.color.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    assert main(["info", str(root)]) == 0  # only the first frame is read without --check
    capsys.readouterr()
    line = run_info(capsys, root, "--check")
    assert "frame-000002.color.png" in line


def test_colour_depth_size_mismatch(tmp_path, capsys):
    root = _seven(tmp_path / "s", colour_size=(32, 24))
    line = run_info(capsys, root)
    assert "frame-000000.color.png" in line and "32x24" in line and "64x48" in line


def test_pose_line_wrong_field_count(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    (root / "frame-000001.pose.txt").write_text("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n")
    line = run_info(capsys, root)
    assert "frame-000001.pose.txt line 2" in line and "3 values" in line


def test_tum_trajectory_line_wrong_field_count(tmp_path, capsys):
    from test_data_tum import _tum_folder
    import cv2

    c, d = tmp_path / "c.png", tmp_path / "d.png"
    cv2.imwrite(str(c), np.zeros((8, 8, 3), np.uint8))
    cv2.imwrite(str(d), np.full((8, 8), 5000, np.uint16))
    _tum_folder(tmp_path / "seq", c, d, 3, np.random.default_rng(0))
    gt = tmp_path / "seq" / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    lines[3] = " ".join(lines[3].split()[:6])
    gt.write_text("\n".join(lines) + "\n")
    line = run_info(capsys, tmp_path / "seq")
    assert "groundtruth.txt line 4" in line and "6 values" in line


def test_rotation_not_orthonormal(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    T = np.eye(4)
    T[:3, :3] *= 1.01
    np.savetxt(root / "frame-000000.pose.txt", T)
    line = run_info(capsys, root)
    assert "frame-000000.pose.txt" in line and "not orthonormal" in line


def test_rotation_within_tolerance_is_accepted(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    T = np.eye(4)
    T[:3, :3] *= 1 + se3.ORTHONORMAL_TOL / 4
    np.savetxt(root / "frame-000000.pose.txt", T)
    assert main(["info", str(root)]) == 0


def test_nan_in_pose(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    (root / "frame-000000.pose.txt").write_text("1 0 0 nan\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    line = run_info(capsys, root)
    assert "frame-000000.pose.txt line 1" in line and "NaN" in line


@pytest.mark.parametrize("fx", ["nan", "0", "-500"])
def test_bad_intrinsics(tmp_path, capsys, fx):
    root = _seven(tmp_path / "s")
    (root / "camera-intrinsics.txt").write_text(f"{fx} 0 32\n0 50 24\n0 0 1\n")
    line = run_info(capsys, root)
    assert "camera-intrinsics.txt line 1" in line and "fx" in line


def test_bad_camera_json(tmp_path, capsys, rng):
    from iglnav_geo.data import RGBDFrame, write_native
    from iglnav_geo.geometry.camera import Camera

    cam = Camera(8, 6, 5.0, 5.0, 3.5, 2.5)
    write_native(tmp_path / "n", [RGBDFrame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), cam)], cam)
    d = cam.to_dict()
    d["fy"] = -5.0
    (tmp_path / "n" / "camera.json").write_text(json.dumps(d))
    line = run_info(capsys, tmp_path / "n")
    assert "camera.json" in line and "fy" in line


def test_unrecognised_folder(tmp_path, capsys):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("hello")
    line = run_info(capsys, tmp_path / "junk")
    assert "unrecognised dataset folder" in line and "junk" in line
    for name in ("7scenes", "tum", "replica", "scannet", "redwood", "native"):
        assert name in line


def test_unknown_format_override(tmp_path, capsys):
    root = _seven(tmp_path / "s")
    line = run_info(capsys, root, "--format", "kitti")
    assert "kitti" in line and "--format" in line


def test_corrupt_png_data_one_line_even_at_fd_level(tmp_path, capfd):
    """libpng reports a bad checksum on fd 2 itself: that text must become part of the one error line."""
    root = _seven(tmp_path / "s")
    f = root / "frame-000000.depth.png"
    b = bytearray(f.read_bytes())
    for i in range(60, len(b) - 20):  # scramble the compressed data, keep the signature and the end chunk
        b[i] ^= 0x5A
    f.write_bytes(bytes(b))
    line = run_info(capfd, root)
    assert "frame-000000.depth.png" in line and "cannot be decoded" in line


def test_partly_decodable_jpeg_is_corrupt(tmp_path, capfd):
    import cv2

    root = _seven(tmp_path / "s")
    (root / "frame-000000.color.png").unlink()
    img = np.random.default_rng(1).integers(0, 255, (48, 64, 3)).astype(np.uint8)
    cv2.imwrite(str(root / "frame-000000.color.jpg"), img)
    data = (root / "frame-000000.color.jpg").read_bytes()
    (root / "frame-000000.color.jpg").write_bytes(data[: len(data) // 2] + b"\xff\xd9")  # cut, end marker kept
    line = run_info(capfd, root)
    assert "frame-000000.color.jpg" in line and "corrupt" in line
