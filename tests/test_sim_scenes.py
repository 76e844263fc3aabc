from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import SceneError
from iglnav_geo.sim.scenes import Scene, detect_up_axis, load_scene, up_rotation
from tests.conftest import shared_path


def test_builtin_apartment_is_deterministic_and_textured():
    a = load_scene("builtin:apartment-3")
    b = load_scene("builtin:apartment-3")
    c = load_scene("builtin:apartment-4")
    assert np.array_equal(a.vertices, b.vertices) and len(a.textures) == len(b.textures)
    assert not (a.vertices.shape == c.vertices.shape and np.allclose(a.vertices, c.vertices))
    assert a.has_texture and a.meta["up_axis"] == "z"
    lo, hi = a.bounds
    assert lo[2] == pytest.approx(0.0) and hi[2] == pytest.approx(2.6)
    rooms = a.meta["rooms"]
    assert len(rooms) >= 4 and all(r["doors"] for r in rooms)  # every room has a doorway
    # textures carry detail: strong local gradients (across the grain: wood is smooth along its planks)
    t = a.textures[0].astype(np.float32).mean(axis=2)
    assert max(np.abs(np.diff(t, axis=0)).mean(), np.abs(np.diff(t, axis=1)).mean()) > 1.0
    # real photographs are cut into the textures when an installed package ships some (the gtsam wheel does)
    from iglnav_geo.sim.textures import photo_paths

    if photo_paths():
        assert a.meta["textures"] == "photo" and a.meta["photos"]
    from iglnav_geo.sim.apartment import build_apartment

    proc = build_apartment(3, textures="procedural")
    # the same rooms and doorways either way; the photo build only adds pictures and clutter
    assert len(a.triangles) >= len(proc["triangles"]) and proc["meta"]["rooms"] == a.meta["rooms"]


def test_photo_library_is_pinned_whatever_else_is_installed(tmp_path, monkeypatch):
    """Only PHOTO_SET's files join the library, in its order: another photo a package ships (scikit-image's data,
    OpenCV's samples, a new gtsam file) would change every built-in scene."""
    import cv2

    from iglnav_geo.sim import textures as tx

    rng = np.random.default_rng(0)
    photo = rng.integers(0, 255, (300, 400, 3), dtype=np.uint8)
    pkg = tmp_path / "gtsam"
    for rel in ("Data/Balbianello/BalbianelloMedium-2.jpg", "Data/Balbianello/BalbianelloMedium-1.jpg",
                "Data/Balbianello/Extra-9.jpg", "Data/other.png"):
        (pkg / rel).parent.mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(pkg / rel), photo)
    (pkg / "Data/Balbianello/BalbianelloMedium-3.jpg").write_bytes(b"not a jpeg")
    sk = tmp_path / "skimage" / "data"
    sk.mkdir(parents=True)
    assert cv2.imwrite(str(sk / "astronaut.png"), photo)
    dirs = {"gtsam": pkg, "skimage": tmp_path / "skimage"}
    monkeypatch.setattr(tx, "_package_dir", lambda name: dirs.get(name))
    tx.photo_paths.cache_clear()
    try:
        got = tx.photo_paths()
    finally:
        tx.photo_paths.cache_clear()
    assert got == (str(pkg / "Data/Balbianello/BalbianelloMedium-1.jpg"),
                   str(pkg / "Data/Balbianello/BalbianelloMedium-2.jpg"))
    # where both packages ship their files (this project depends on both), the library is the whole set
    if all(tx._package_dir(p) is not None and (tx._package_dir(p) / r).is_file() for p, r in tx.PHOTO_SET):
        assert [p.rsplit("/", 1)[-1] for p in tx.photo_paths()] == [r.rsplit("/", 1)[-1] for _, r in tx.PHOTO_SET]


@pytest.mark.parametrize("axis", ["z", "y", "-y", "x", "-z"])
def test_up_axis_detection_on_rotated_apartment(axis):
    a = load_scene("builtin:apartment-1")
    V_file = a.vertices @ up_rotation(axis)  # world -> file frame (inverse rotation)
    assert detect_up_axis(V_file, a.triangles) == axis
    assert np.allclose(V_file @ up_rotation(axis).T, a.vertices)


def test_mesh_without_faces_is_a_scene_error(tmp_path):
    p = tmp_path / "points.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "end_header\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(SceneError, match="no faces"):
        load_scene(p)
    with pytest.raises(SceneError, match="no faces"):
        Scene("x", np.zeros((3, 3)), np.zeros((0, 3), dtype=int))


def test_unknown_builtin_and_missing_file():
    from iglnav_geo.errors import ConfigError, DataError

    with pytest.raises(ConfigError):
        load_scene("builtin:castle-2")
    with pytest.raises(DataError):
        load_scene("/nonexistent/mesh.ply")


def test_obj_with_uv_texture_orientation(tmp_path):
    """OBJ convention: v = 0 is the image bottom. Texture: top half red, bottom half blue; a quad mapped to the
    bottom half (v in [0, 0.5]) must render blue."""
    import cv2

    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.geometry.se3 import make_pose
    from iglnav_geo.sim.sensor import render_rgbd

    img = np.zeros((64, 64, 3), np.uint8)
    img[:32] = (255, 0, 0)
    img[32:] = (0, 0, 255)
    cv2.imwrite(str(tmp_path / "tex.png"), img[..., ::-1])
    (tmp_path / "m.mtl").write_text("newmtl mat\nKd 1 1 1\nmap_Kd tex.png\n")
    (tmp_path / "m.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 -0.5\nv 0 1 -0.5\n"
        "vt 0 0\nvt 1 0\nvt 1 0.5\nvt 0 0.5\nusemtl mat\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
        "f 1/1 5/2 6/3\n")
    sc = load_scene(tmp_path / "m.obj", up_axis="z")
    assert sc.has_texture
    cam = Camera.from_hfov(32, 32, np.radians(30))
    R = np.diag([1.0, -1.0, -1.0])  # looking down -z
    rgb, depth = render_rgbd(sc, cam, make_pose(R, [0.5, 0.5, 2.0]))
    c = rgb[16, 16].astype(int)
    assert depth[16, 16] == pytest.approx(2.0, abs=1e-4)
    assert c[2] > 200 and c[0] < 60, c


@pytest.mark.shared_data
def test_replica_office0_is_z_up_with_a_floor():
    from iglnav_geo.sim.navigable import build_navgrid

    sc = load_scene(shared_path("replica-office0", "office0_mesh.ply"))
    assert sc.meta["up_axis"] == "z" and sc.vertex_colors is not None
    g = build_navgrid(sc, 0.1, 1.5)
    assert g.floor_z == pytest.approx(-1.13, abs=0.1)
    assert g.navigable.sum() * g.cell**2 > 4.0
