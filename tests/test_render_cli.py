"""`iglnav render`: colour PNG and 16-bit depth PNG (mm) from a map directory, JSON keys, errors as one line."""
from __future__ import annotations

import json

import numpy as np

from iglnav_geo.cli import main
from iglnav_geo.gaussians.ply import save_ply
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera


def _map(tmp_path, rng):
    """A wall of red Gaussians at z = 2.5 m in front of a camera at the origin (identity pose, OpenCV frame)."""
    xs = np.linspace(-2, 2, 80)
    X, Y = np.meshgrid(xs, xs)
    n = X.size
    means = np.stack([X.ravel(), Y.ravel(), np.full(n, 2.5)], 1)
    rgb = np.tile([0.9, 0.1, 0.1], (n, 1))
    g = Gaussians.from_rgb(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.tile([0.04, 0.04, 0.004], (n, 1)),
                           np.full(n, 0.95), rgb)
    d = tmp_path / "map"
    d.mkdir()
    save_ply(d / "map.ply", g)
    return d


def test_render_cli_writes_colour_and_depth(tmp_path, rng, capsys):
    import cv2

    mapdir = _map(tmp_path, rng)
    cam = Camera(96, 72, 80.0, 80.0, 47.5, 35.5)
    cam.to_json(tmp_path / "cam.json")
    T = np.eye(4)
    (tmp_path / "pose.txt").write_text(" ".join(f"{v:.6f}" for v in se3.pose_to_tum(T)) + "\n")  # one TUM line
    out = tmp_path / "out" / "view.png"
    rc = main(["render", str(mapdir), "--pose", str(tmp_path / "pose.txt"), "--camera", str(tmp_path / "cam.json"),
               "--out", str(out), "--json"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = json.loads(cap.out)
    assert res["depth_image"] == str(tmp_path / "out" / "view_depth.png")
    assert res["n_gaussians"] == 6400 and res["coverage"] > 0.99 and res["backend"] in ("numba", "torch")
    img = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)[..., ::-1]
    dep = cv2.imread(res["depth_image"], cv2.IMREAD_UNCHANGED)
    assert img.shape == (72, 96, 3) and dep.shape == (72, 96) and dep.dtype == np.uint16
    assert abs(int(np.median(dep)) - 2500) <= 2
    med = np.median(img.reshape(-1, 3), 0)
    assert med[0] > 200 and med[1] < 50 and med[2] < 50
    # a 4x4 pose file: move the camera 0.5 m back -> depth 3.0 m
    T[2, 3] = -0.5
    np.savetxt(tmp_path / "pose44.txt", T)
    rc = main(["render", str(mapdir / "map.ply"), "--pose", str(tmp_path / "pose44.txt"), "--camera",
               str(tmp_path / "cam.json"), "--out", str(tmp_path / "b.png"), "--depth-out", str(tmp_path / "bd.png")])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "of the map's 6400 Gaussians" in cap.out
    dep = cv2.imread(str(tmp_path / "bd.png"), cv2.IMREAD_UNCHANGED)
    assert abs(int(np.median(dep)) - 3000) <= 2


def test_render_cli_bad_input_is_one_line(tmp_path, rng, capsys):
    mapdir = _map(tmp_path, rng)
    Camera(32, 24, 30.0, 30.0, 15.5, 11.5).to_json(tmp_path / "cam.json")
    np.savetxt(tmp_path / "pose.txt", np.eye(4))
    base = ["render", str(mapdir), "--pose", str(tmp_path / "pose.txt"), "--camera", str(tmp_path / "cam.json"),
            "--out", str(tmp_path / "x.png")]
    (tmp_path / "badpose.txt").write_text("1 2 3\n")
    (tmp_path / "badcam.json").write_text('{"width": 32, "height": 24, "fx": -1, "fy": 30, "cx": 1, "cy": 1}')
    cases = [
        (["render", str(tmp_path / "nomap")] + base[2:], "map file not found"),
        (base[:3] + [str(tmp_path / "badpose.txt")] + base[4:], "pose"),
        (base[:5] + [str(tmp_path / "badcam.json")] + base[6:], "fx"),
        (base[:-1] + [str(tmp_path / "x.tiff")], "--out"),
        (base + ["--background", "1,2"], "--background"),
        (base + ["--backend", "vulkan"], "backend"),
        (base + ["--depth-mode", "mean"], "depth mode"),
        (base + ["--backend", "gsplat"], "gsplat"),
    ]
    for args, needle in cases:
        rc = main(args)
        err = capsys.readouterr().err
        assert rc == 2, (args, err)
        assert err.startswith("error: ") and err.count("\n") == 1 and needle in err, err
        assert "Traceback" not in err
    assert not (tmp_path / "x.png").exists()


def test_render_help_has_example(capsys):
    rc = main(["render", "--help"])
    out = capsys.readouterr().out
    assert rc == 0 and "Example: iglnav render" in out
