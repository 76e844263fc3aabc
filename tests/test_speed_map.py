"""The Gaussian map's voxel hash against its references: a dict under random inserts, erases and growth, and the
map itself against the same map over an Open3D HashMap (bitwise the same Gaussians, embedding and counts)."""
import numpy as np
import pytest

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
from iglnav_geo.gaussians.voxel_hash import VoxelHash
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.geometry.se3 import so3_exp

CAM = Camera(120, 90, 100.0, 100.0, 59.5, 44.5)


def test_voxel_hash_answers_as_a_dict():
    rng = np.random.default_rng(0)
    h, ref = VoxelHash(8), {}
    for step in range(60):
        keys = rng.integers(-40, 40, (rng.integers(1, 400), 3)).astype(np.int32)
        keys = np.unique(keys, axis=0)
        if step % 3 == 2:  # erase some held and some absent keys
            done = h.erase(keys)
            assert done.tolist() == [tuple(k) in ref for k in keys.tolist()]
            for k in keys.tolist():
                ref.pop(tuple(k), None)
        else:
            vals = rng.integers(0, 10**6, len(keys))
            done = h.insert(keys, vals)
            assert done.tolist() == [tuple(k) not in ref for k in keys.tolist()]
            for k, v, d in zip(keys.tolist(), vals.tolist(), done):
                if d:
                    ref[tuple(k)] = v  # a held key keeps its value (Open3D's insert)
        q = rng.integers(-45, 45, (500, 3)).astype(np.int32)
        assert h.lookup(q).tolist() == [ref.get(tuple(k), -1) for k in q.tolist()]
        assert h.size() == len(ref)
    assert h.capacity() > 8 and 2 * len(ref) <= h.capacity()  # it grew and stays at most half full
    buf, found = h.find(np.array(list(ref)[:5], np.int32))
    assert found.numpy().all() and buf.numpy().tolist() == [ref[k] for k in list(ref)[:5]]


def test_voxel_hash_refuses_keys_it_cannot_pack():
    from iglnav_geo.errors import DataError

    h = VoxelHash()
    h.insert(np.array([[(1 << 20) - 1, -(1 << 20) + 1, 0]], np.int32), [7])
    assert h.lookup(np.array([[(1 << 20) - 1, -(1 << 20) + 1, 0]])).tolist() == [7]
    with pytest.raises(DataError, match="voxel index of 1048576"):
        h.lookup(np.array([[0, 1 << 20, 0]]))


class _Open3dHash:
    """The map's voxel hash over ``open3d.core.HashMap`` (the reference)."""

    def __init__(self):
        import open3d as o3d

        self.o3d = o3d
        self.h = o3d.core.HashMap(1 << 14, o3d.core.int32, (3,), o3d.core.int32, (1,))

    def lookup(self, keys):
        buf, found = self.h.find(self.o3d.core.Tensor(np.ascontiguousarray(keys, np.int32)))
        found = found.numpy().astype(bool)
        out = np.full(len(found), -1, np.int64)
        out[found] = self.h.value_tensor().numpy()[buf.numpy()[found], 0]
        return out

    def insert(self, keys, values):
        self.h.insert(self.o3d.core.Tensor(np.ascontiguousarray(keys, np.int32)),
                      self.o3d.core.Tensor(np.asarray(values, np.int32)[:, None]))

    def erase(self, keys):
        self.h.erase(self.o3d.core.Tensor(np.ascontiguousarray(keys, np.int32)))

    def size(self):
        return self.h.size()


def _frame(k: int, rng) -> RGBDFrame:
    """A room corner (floor z = 0, walls x = 3 and y = 2.5) with a noisy texture, seen from a turning camera."""
    yaw, pos = 0.35 * k, np.array([0.15 * k, 0.1 * k, 1.1])
    R = so3_exp(np.array([0.0, 0.0, yaw])) @ so3_exp(np.array([0.0, 0.5, 0.0])) @ \
        np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, pos
    rays = CAM.rays() @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = [(0.0 - pos[2]) / rays[..., 2], (3.0 - pos[0]) / rays[..., 0], (2.5 - pos[1]) / rays[..., 1]]
    t = np.min([np.where(np.isfinite(x) & (x > 0), x, np.inf) for x in ts], axis=0)
    depth = np.where(t < 6, t * (1 + 0.002 * rng.standard_normal(t.shape)), 0).astype(np.float32)
    rgb = rng.integers(0, 255, (CAM.height, CAM.width, 3)).astype(np.uint8)
    return RGBDFrame(rgb, depth, CAM, T, index=k)


@pytest.mark.parametrize("budget", [10**6, 1500])
def test_the_map_over_the_voxel_hash_is_the_map_over_open3d(budget):
    cfg = dict(voxel_size=0.05, stride=3, feature_dim=4, weights=None, align="world", prune_every=2,
               density_min_age=1, max_gaussians=budget)
    rng = np.random.default_rng(1)
    frames = [_frame(k, rng) for k in range(8)]
    a, b = GaussianMap(GaussianMapConfig(**cfg)), GaussianMap(GaussianMapConfig(**cfg))
    b._hash = _Open3dHash()
    for f in frames:
        assert a.integrate(f) == b.integrate(f)
    assert a.stats == b.stats and a.stats["pruned_density"] + a.stats["evicted"] > 0
    moved = a.live_slots()[::3]
    D = np.eye(4)
    D[:3, 3] = [0.031, -0.02, 0.0]
    assert np.array_equal(a.transform_slots(moved, D), b.transform_slots(moved, D))
    ga, gb = a.gaussians(), b.gaussians()
    for k in ("means", "quats", "scales", "opacities", "sh", "features"):
        assert np.array_equal(getattr(ga, k), getattr(gb, k))
    ea, eb = a.embedding(), b.embedding()
    assert np.array_equal(ea["counts"], eb["counts"]) and np.array_equal(ea["features"], eb["features"])
    assert a._hash.size() == b._hash.size() == len(a)
