"""GaussianMap on synthetic frames with known geometry: de-duplication, budget, pruning, embedding, files."""
from __future__ import annotations

import numpy as np
import pytest

import open3d  # noqa: F401
import torch  # noqa: F401

from iglnav_geo.data.frame import RGBDFrame  # noqa: E402
from iglnav_geo.gaussians.embedding import PillarGrid, align_from_gravity, estimate_alignment  # noqa: E402
from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig  # noqa: E402
from iglnav_geo.geometry.camera import Camera  # noqa: E402
from iglnav_geo.geometry.se3 import quat_wxyz_to_rot, so3_exp  # noqa: E402

CAM = Camera(160, 120, 140.0, 140.0, 79.5, 59.5)
FLOOR_N, FLOOR_C = np.array([0.0, 0.0, 1.0]), 0.0  # the floor z = 0


def look_pose(pos, yaw, pitch) -> np.ndarray:
    """Camera-to-world for a camera at ``pos`` (z-up world) looking along ``yaw``, pitched down by ``pitch``."""
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam z forward = world x, y down = -z
    R = so3_exp(np.array([0.0, 0.0, yaw])) @ so3_exp(np.array([0.0, pitch, 0.0])) @ R0
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pos
    return T


def floor_frame(T: np.ndarray, index: int, rng) -> RGBDFrame:
    rays = CAM.rays() @ T[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (FLOOR_C - T[2, 3]) / rays[..., 2]
    depth = np.where(np.isfinite(t) & (t > 0) & (t < 8), t, 0).astype(np.float32)
    pts = T[:3, 3] + rays * t[..., None]
    checker = ((np.floor(pts[..., 0] * 4) + np.floor(pts[..., 1] * 4)) % 2).astype(np.uint8)
    rgb = np.stack([checker * 200 + 20, 80 + checker * 50, 200 - checker * 150], -1).astype(np.uint8)
    return RGBDFrame(rgb, depth, CAM, T, index=index)


def frames(rng, n=6):
    return [floor_frame(look_pose([0.2 * i, 0.1 * i, 1.2], 0.15 * i, 0.6), i, rng) for i in range(n)]


def cfg(**kw):
    base = dict(voxel_size=0.04, stride=4, feature_dim=8, weights=None, align="world")
    base.update(kw)
    return GaussianMapConfig(**base)


def test_gaussians_lie_on_the_surface_one_per_voxel(rng):
    m = GaussianMap(cfg())
    for f in frames(rng):
        m.integrate(f)
    g = m.gaussians()
    assert len(g) > 100
    assert np.abs(g.means[:, 2]).max() < 1e-3  # on the floor (averaging within a voxel keeps them on the plane)
    keys = np.floor(g.means / m.config.voxel_size).astype(np.int64)
    assert len(np.unique(keys, axis=0)) == len(g)  # de-duplicated: one Gaussian per voxel
    # discs lie flat on the floor: axis vertical
    axis_z = quat_wxyz_to_rot(g.quats)[:, 2, 2]   # the world z of the discs' local z axes
    assert np.abs(axis_z).min() > np.cos(np.radians(2))
    # merged Gaussians cover their voxel in the plane but stay thin across it
    assert (g.scales[:, :2] >= 0.4 * m.config.voxel_size - 1e-6).all()
    assert np.median(g.scales[:, 2]) < 0.2 * np.median(g.scales[:, 0])


def test_reintegrating_a_frame_merges_instead_of_adding(rng):
    fr = frames(rng, 2)
    m = GaussianMap(cfg())
    m.integrate(fr[0])
    n0 = len(m)
    info = m.integrate(fr[0])
    assert info["new"] == 0 and info["merged"] == n0
    assert len(m) == n0
    m.integrate(fr[1])
    assert len(m) > n0


def test_memory_budget_holds(rng):
    m = GaussianMap(cfg(voxel_size=0.02, max_gaussians=1500))
    for i in range(10):
        f = floor_frame(look_pose([0.5 * i, -0.3 * i, 1.0], 0.4 * i, 0.7), i, rng)
        m.integrate(f)
        assert len(m) <= 1500
        # the hash map and the storage agree
        g = m.gaussians()
        _, found = m._hash.find(m._o3d.core.Tensor(np.floor(g.means / 0.02).astype(np.int32)))
        assert found.numpy().all()
        assert m._hash.size() == len(m)
    assert m.stats["evicted"] > 0


def test_density_pruning_removes_isolated_floaters(rng):
    m = GaussianMap(cfg(prune_every=1, density_min_age=2))
    fr = frames(rng, 6)
    m.integrate(fr[0])
    from iglnav_geo.gaussians.types import Gaussians

    floater = Gaussians.from_rgb(np.array([[0.3, 0.2, 0.9]], np.float32), np.array([[1, 0, 0, 0]], np.float32),
                                 np.full((1, 3), 0.01, np.float32), np.array([0.9], np.float32),
                                 np.array([[0.5, 0.5, 0.5]], np.float32), np.zeros((1, 8), np.float32))
    n_before = len(m)
    assert m.insert(floater) == {"new": 1, "merged": 0}
    assert len(m) == n_before + 1

    def floater_live():   # its voxel: floor(p / 0.04)
        return bool((m.active[:m._n] & (m.voxel_key[:m._n] == [7, 5, 22]).all(1)).any())

    assert floater_live()
    for f in fr[1:]:
        m.integrate(f)
    g = m.gaussians()
    assert not floater_live()                  # the floater at z = 0.9 is gone ...
    assert np.abs(g.means[:, 2]).max() < 1e-3  # ... and everything left lies on the floor
    assert m.stats["pruned_density"] >= 1


def test_embedding_is_incremental_and_exact(rng):
    m = GaussianMap(cfg(max_gaussians=2500, voxel_size=0.03))
    for i, f in enumerate(frames(rng, 8)):
        m.integrate(f)
    g = m.gaussians()
    inc = m.embedding()
    ref = PillarGrid.from_points(g.means, g.features, 8, m.config.embedding, m.T_align).dense()
    assert inc["features"].shape == ref["features"].shape
    np.testing.assert_array_equal(inc["counts"], ref["counts"])
    np.testing.assert_allclose(inc["features"], ref["features"], atol=1e-4)
    np.testing.assert_allclose(inc["origin"], ref["origin"])
    assert inc["counts"].sum() == len(m)
    occ = inc["counts"] > 0
    np.testing.assert_allclose(inc["features"][occ].sum(-1), 1.0, atol=1e-4)  # means of soft histograms


def test_alignment_from_normals_recovers_gravity():
    rng = np.random.default_rng(3)
    g_true = so3_exp(np.array([0.3, -0.2, 0.0])) @ np.array([0.0, 0.0, -1.0])
    floor = np.tile(-g_true, (500, 1)) + rng.normal(0, 0.05, (500, 3))
    walls = rng.normal(size=(700, 3))
    walls -= np.outer(walls @ g_true, g_true)
    nrm = np.concatenate([floor, walls])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    cam_down = so3_exp(np.array([0.2, 0.1, 0.0])) @ g_true  # the camera is held only roughly upright
    g, frac = estimate_alignment(nrm, cam_down)
    assert np.degrees(np.arccos(np.clip(g @ g_true, -1, 1))) < 1.0
    T = align_from_gravity(g_true)
    np.testing.assert_allclose(T[:3, :3] @ g_true, [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_save_load_continue(tmp_path, rng):
    from plyfile import PlyData

    fr = frames(rng, 4)
    m = GaussianMap(cfg())
    for f in fr[:3]:
        m.integrate(f)
    paths = m.save(tmp_path)
    ply = PlyData.read(str(paths["map"]))
    names = [p.name for p in ply["vertex"].properties]
    std = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(45)]
           + ["opacity"]
           + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])
    assert names[:len(std)] == std
    assert names[len(std):] == [f"feat_{i}" for i in range(8)]
    v = ply["vertex"]
    g = m.gaussians()
    np.testing.assert_allclose(v["x"], g.means[:, 0])
    np.testing.assert_allclose(v["opacity"], np.log(g.opacities / (1 - g.opacities)), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(v["scale_2"], np.log(g.scales[:, 2]), rtol=1e-5, atol=1e-5)
    emb = np.load(paths["embedding"])
    assert emb["features"].ndim == 4 and emb["features"].shape[-1] == 8

    back = GaussianMap.load(tmp_path)
    gb = back.gaussians()
    assert len(gb) == len(g)
    o = np.lexsort(g.means.T)
    ob = np.lexsort(gb.means.T)
    np.testing.assert_allclose(gb.means[ob], g.means[o], atol=1e-6)
    np.testing.assert_allclose(gb.scales[ob], g.scales[o], rtol=1e-4)
    np.testing.assert_allclose(gb.features[ob], g.features[o], atol=1e-6)
    np.testing.assert_allclose(back.embedding()["features"], m.embedding()["features"], atol=1e-5)
    # continue mapping: the loaded map and the original stay identical
    m.integrate(fr[3])
    back.integrate(fr[3])
    assert len(back) == len(m)
    np.testing.assert_allclose(np.sort(back.gaussians().means[:, 0]), np.sort(m.gaussians().means[:, 0]), atol=1e-5)


def _one_per_voxel(keys: np.ndarray, vs: float, above: float):
    """Gaussians whose float64 means lie ``above`` (m) over the lower corner of each voxel ``keys``."""
    from iglnav_geo.gaussians.types import Gaussians

    n = len(keys)
    means = keys * vs + above                       # float64: floor(means / vs) == keys
    return Gaussians.from_rgb(means, np.tile([1.0, 0, 0, 0], (n, 1)), np.full((n, 3), 0.01), np.full(n, 0.9),
                              np.full((n, 3), 0.5), np.zeros((n, 8)))


def test_remove_erases_the_key_used_at_insert_for_means_just_above_voxel_boundaries(rng):
    """Means just above a voxel boundary (float64 input) can round to the voxel below in the float32 storage; the
    hash entry must still be the one made at insert (before the fix, remove recomputed the key from the stored
    float32 mean: 51 of 400 stale entries in the review's test, all 400 of these)."""
    vs = 0.04
    m = GaussianMap(cfg(voxel_size=vs))
    keys = np.stack(np.meshgrid(np.arange(-10, 10), np.arange(3, 23), [-7], indexing="ij"), -1).reshape(-1, 3)
    g = _one_per_voxel(keys, vs, 1e-9)
    stored = np.floor(g.means.astype(np.float32).astype(np.float64) / vs)
    assert (stored != keys).any(axis=1).sum() > 20          # the case this test is about does occur
    assert m.insert(g) == {"new": 400, "merged": 0} and m._hash.size() == 400
    m.remove(np.flatnonzero(m.active[:m._n]))
    assert len(m) == 0 and m._hash.size() == 0              # no stale entries left behind
    assert m.insert(g) == {"new": 400, "merged": 0}         # re-inserting allocates; nothing merges into a ghost
    assert len(m) == 400 and m._hash.size() == 400


def test_bad_config_and_unposed_frame(rng):
    from iglnav_geo.errors import ConfigError, DataError

    with pytest.raises(ConfigError):
        GaussianMap(cfg(voxel_size=0))
    f = frames(rng, 1)[0]
    f.T_world_cam = None
    with pytest.raises(DataError):
        GaussianMap(cfg()).integrate(f)
