"""Bad input through the CLI (`iglnav info`): exit code 2 and one stderr line `error: ...` naming the file."""
from __future__ import annotations

import json
from pathlib import Path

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


# ------------------------------------------------------------------------------------------ the sweep: every command
# Bad input across all commands, in-process: exit code 2, exactly one stderr line `error: what, where, expected ...`,
# no traceback, nothing written under the test's folder. {S} a 7-Scenes folder, {M} a map of it, {E} an episode file,
# {I} a photo, {C} its camera JSON, {G} a garbage file, {N} a missing path, {O} an output path (never created),
# {D} an existing file used where a folder is wanted.
SWEEP = [
    # info
    ("info {N}", "not found"), ("info {S} --format kitti", "kitti"), ("info {G}", "G.txt"),
    ("info {S} --camera-json {S}", "folder"), ("info {S} --ground-truth magic", "magic"),
    ("info {S} --registration sideways", "sideways"), ("info {S} --calibration {N}", "N"),
    ("info {S} --calibration {G}", "G.txt"),
    # odometry
    ("odometry {N} --out {O}.txt", "not found"), ("odometry {S} --method magic --out {O}.txt", "--method"),
    ("odometry {S} --voxel-size -1 --out {O}.txt", "--voxel-size"), ("odometry {S} --max-range 0 --out {O}.txt",
                                                                    "--max-range"),
    ("odometry {S} --frames 100:200:2 --out {O}.txt", "100:200:2"), ("odometry {S} --frames a:b --out {O}.txt",
                                                                     "a:b"),
    ("odometry {S} --config {N} --out {O}.txt", "N"), ("odometry {S} --config {G} --out {O}.txt", "G.txt"),
    ("odometry {S} --out {S}", "folder"), ("odometry {S} --format tum --out {O}.txt", "tum"),
    # map
    ("map {N} --out {O}", "not found"), ("map {S} --poses magic --out {O}", "--poses"),
    ("map {S} --voxel 0 --out {O}", "--voxel"), ("map {S} --stride 0 --out {O}", "--stride"),
    ("map {S} --cell -1 --out {O}", "--cell"), ("map {S} --z-bin 0 --out {O}", "--z-bin"),
    ("map {S} --max-gaussians 0 --out {O}", "--max-gaussians"), ("map {S} --polish -1 --out {O}", "--polish"),
    ("map {S} --weights {N} --out {O}", "--weights"), ("map {S} --keep-lost --out {O}", "--keep-lost"),
    ("map {S} --frames 100:200:2 --out {O}", "100:200:2"), ("map {S} --frames 0:3:0 --out {O}", "0:3:0"),
    ("map {S} --out {D}", "file"), ("map {S} --resume {N} --out {O}", "N"), ("map {S} --config {G} --out {O}",
                                                                             "G.txt"),
    ("map {S} --rerun {O}.txt --out {O}", ".rrd"), ("map {S} --align sideways --out {O}", "sideways"),
    ("map {S} --format kitti --out {O}", "kitti"),
    # localize
    ("localize {N} --goal-rgb {I} --out {O}.json", "N"), ("localize {M} --goal-rgb {N} --out {O}.json", "N"),
    ("localize {M} --goal-rgb {G} --out {O}.json", "G.txt"), ("localize {M} --goal-rgb {I} --out {O}.txt", ".json"),
    ("localize {M} --goal-rgb {I} --candidates 0 --out {O}.json", "--candidates"),
    ("localize {M} --goal-rgb {I} --goal-hfov 200 --out {O}.json", "--goal-hfov"),
    ("localize {M} --goal-rgb {I} --goal-hfov 60 --goal-camera {C} --out {O}.json", "--goal-camera"),
    ("localize {M} --goal-rgb {I} --goal-camera {G} --out {O}.json", "G.txt"),
    ("localize {M} --goal-rgb {I} --goal-depth {G} --out {O}.json", "G.txt"),
    ("localize {M} --goal-rgb {I} --init {G} --out {O}.json", "G.txt"),
    ("localize {M} --goal-rgb {I} --matcher magic --out {O}.json", "magic"),
    ("localize {M} --goal-rgb {I} --config {G} --out {O}.json", "G.txt"),
    ("localize {M} --goal-rgb {I} --rerun {O}.txt --out {O}.json", ".rrd"),
    # localize-coarse
    ("localize-coarse {N} --goal-rgb {I} --out {O}.json", "embedding.npz"),
    ("localize-coarse {M} --goal-rgb {I} --level 9 --out {O}.json", "level"),
    ("localize-coarse {M} --goal-rgb {I} --pitch-band 40:-40 --out {O}.json", "--pitch-band"),
    ("localize-coarse {M} --goal-rgb {I} --pitch-band x --out {O}.json", "--pitch-band"),
    ("localize-coarse {M} --goal-rgb {I} --kernel-size 4 --out {O}.json", "kernel"),
    ("localize-coarse {M} --goal-rgb {I} --variant magic --out {O}.json", "magic"),
    ("localize-coarse {M} --goal-rgb {I} --weights {N} --out {O}.json", "N"),
    # eval-localization
    ("eval-localization --out {O}.json", "DATA"), ("eval-localization {S} --episodes {E} --out {O}.json", "DATA"),
    ("eval-localization {S} --out {O}.txt", ".json"), ("eval-localization {S} --stage magic --out {O}.json",
                                                       "magic"),
    ("eval-localization {S} --init perturb:1m --out {O}.json", "--init"),
    ("eval-localization {S} --stage fine --init sideways --out {O}.json", "sideways"),
    ("eval-localization {S} --goal-source photo --out {O}.json", "--goal-source"),
    ("eval-localization {S} --matcher magic --stage fine --out {O}.json", "magic"),
    ("eval-localization {S} --level 0 --out {O}.json", "level"),
    ("eval-localization {S} --map-frames 100:200:2 --goal-frames 1:2 --out {O}.json", "100:200:2"),
    ("eval-localization {S} --config {G} --out {O}.json", "G.txt"),
    ("eval-localization --episodes {N} --out {O}.json", "N"),
    # render
    ("render {N} --frame 0 --camera {C} --out {O}.png", "map"), ("render {M} --camera {C} --out {O}.png", "--pose"),
    ("render {M} --frame 0 --pose {G} --camera {C} --out {O}.png", "--pose"),
    ("render {M} --frame 99 --camera {C} --out {O}.png", "99"),
    ("render {M} --frame 0 --camera {C} --out {O}.txt", ".png"),
    ("render {M} --frame 0 --camera {G} --out {O}.png", "G.txt"),
    ("render {M} --frame 0 --camera {C} --background 2,0,0 --out {O}.png", "--background"),
    ("render {M} --frame 0 --camera {C} --min-alpha 2 --out {O}.png", "--min-alpha"),
    ("render {M} --frame 0 --camera {C} --pose-frame sideways --out {O}.png", "sideways"),
    ("render {M} --frame 0 --camera {C} --depth-out {O}.jpg --out {O}.png", "--depth-out"),
    ("render {M} --pose {G} --camera {C} --out {O}.png", "G.txt"),
    # episodes
    ("episodes builtin:apartment-1 --protocol magic --out {O}.json", "magic"),
    ("episodes builtin:apartment-1 --n 0 --out {O}.json", "--n"),
    ("episodes builtin:apartment-1 --out {O}.txt", ".json"),
    ("episodes {N} --out {O}.json", "N"), ("episodes builtin:apartment-1 --up-axis w --out {O}.json", "--up-axis"),
    ("episodes builtin:apartment-1 --success-distance -1 --out {O}.json", "--success-distance"),
    ("episodes builtin:apartment-1 --config {G} --out {O}.json", "G.txt"),
    # navigate
    ("navigate {N} --agent random --out {O}", "N"), ("navigate {E} --agent nobody --out {O}", "--agent"),
    ("navigate {E} --agent random --workers 0 --out {O}", "--workers"),
    ("navigate {E} --agent random --limit 0 --out {O}", "--limit"),
    ("navigate {E} --agent random --agent-pose magic --out {O}", "--agent-pose"),
    ("navigate {E} --agent random --out {D}", "file"),
    ("navigate {E} --agent random --ray-address 127.0.0.1:1 --out {O}", "Ray"),
    ("navigate {E} --agent random --ray-address nowhere --out {O}", "HOST:PORT"),
    ("navigate {E} --agent random --config {G} --out {O}", "G.txt"),
    ("navigate {G} --agent random --out {O}", "G.txt"),
    ("navigate {E} --agent random --rerun {O}.txt --out {O}", ".rrd"),
    ("navigate {E} --agent random --success-distance -1 --out {O}", "success"),
    # run-robot
    ("run-robot {S} --agent igl --out {O}", "--goal-photo"), ("run-robot {S} --agent match-only --out {O}",
                                                              "--goal-photo"),
    ("run-robot {S} --agent random --goal-photo {I} --out {O}", "--agent"),
    ("run-robot {S} --agent oracle --out {O}", "privileged"), ("run-robot {S} --agent nobody --out {O}", "--agent"),
    ("run-robot {S} --steps 0 --out {O}", "--steps"), ("run-robot {S} --odometry magic --out {O}", "--odometry"),
    ("run-robot {S} --goal-hfov 60 --out {O}", "--goal-photo"), ("run-robot {N} --out {O}", "N"),
    ("run-robot {S} --frames 100:200:2 --out {O}", "100:200:2"),
    ("run-robot {S} --agent igl --goal-photo {N} --out {O}", "N"),
    ("run-robot {S} --out {D}", "file"),
    # odometry-drift, demo, bench, train, calibrate
    ("odometry-drift --methods magic", "--methods"), ("odometry-drift --agent oracle", "--agent"),
    ("odometry-drift --protocol magic", "--protocol"), ("odometry-drift --noise -1", "--noise"),
    ("odometry-drift --min-range 9", "--min-range"), ("odometry-drift --out {O}.txt", ".json"),
    ("demo --agent nobody --out {O}", "--agent"), ("demo --difficulty extreme --out {O}", "--difficulty"),
    ("demo --config {G} --out {O}", "G.txt"), ("demo --out {D}", "file"), ("demo --rerun {O}.txt --out {O}", ".rrd"),
    ("bench nothing", "nothing"), ("bench sensor --out {O}.txt", ".json"),
    ("train gaussians --lr -1 --out {O}.pt", "--lr"), ("train gaussians --scenes a,b --out {O}.pt", "--scenes"),
    ("train gaussians --out {O}.txt", ".pt"), ("train coarse --scenes x --out {O}.pt", "--scenes"),
    ("train coarse --level 9 --out {O}.pt", "level"),
    # the command line itself
    ("map", "'data'"), ("localize {M} --out {O}.json", "--goal-rgb"), ("navigate {E} --agent random --workers x "
                                                                    "--out {O}", "--workers"),
    ("nosuchcommand", "nosuchcommand"), ("map {S} --no-such-option --out {O}", "--no-such-option"),
]


@pytest.fixture(scope="module")
def sweep_world(tmp_path_factory):
    import cv2

    root = tmp_path_factory.mktemp("sweep")
    seven = _seven(root / "S", n=3)
    assert main(["map", str(seven), "--frames", "0:2", "--stride", "8", "--out", str(root / "M")]) == 0
    assert main(["episodes", "builtin:apartment-1", "--n", "3", "--out", str(root / "E.json")]) == 0
    cv2.imwrite(str(root / "I.png"), np.full((48, 64, 3), 90, np.uint8))
    (root / "C.json").write_text(json.dumps({"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 32, "cy": 24}))
    (root / "G.txt").write_text("not what anyone expects {\n")
    (root / "D.txt").write_text("a file\n")
    names = {k: str(root / v) for k, v in dict(S="S", M="M", E="E.json", I="I.png", C="C.json", G="G.txt",
                                               N="N", O="out/O", D="D.txt").items()}
    return root, names


def _tree(root):
    return {str(p.relative_to(root)): (p.is_dir(), p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*"))}


def test_the_sweep_is_large():
    assert len(SWEEP) >= 85 and len({a for a, _ in SWEEP}) == len(SWEEP)
    commands = {a.split()[0] for a, _ in SWEEP}
    assert {"info", "odometry", "map", "localize", "localize-coarse", "eval-localization", "render", "episodes",
            "navigate", "run-robot", "odometry-drift", "demo", "bench", "train"} <= commands


@pytest.mark.parametrize("line, needle", SWEEP, ids=[a for a, _ in SWEEP])
def test_sweep(sweep_world, capfd, line, needle):
    root, names = sweep_world
    args = [a.format(**names) for a in line.split()]
    capfd.readouterr()
    before = _tree(root)
    rc = main(args)
    cap = capfd.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2, (rc, cap.out[-500:], cap.err[-2000:])
    assert len(lines) == 1 and lines[0].startswith("error: "), cap.err[-2000:]
    assert "Traceback" not in cap.err + cap.out
    e = lines[0]
    assert "expected" in e and e.count(", ") >= 2, e           # what, where, expected
    assert needle.format(**{k: Path(v).name for k, v in names.items()}) in e, (needle, e)
    assert _tree(root) == before, "something was written"
    assert not (root / "out").exists()
