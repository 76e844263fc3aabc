"""GaussianMap.gaussians() is cached until the map changes: every mutation (integrate, insert, prune, remove,
re-anchoring, appearance) must give a fresh export equal to one computed from scratch."""
from __future__ import annotations

import numpy as np

import open3d  # noqa: F401
import torch  # noqa: F401

from iglnav_geo.gaussians.map import GaussianMap  # noqa: E402
from tests.test_map_core import cfg, frames  # noqa: E402

FIELDS = ("means", "quats", "scales", "opacities", "sh", "features")


def fresh(m: GaussianMap):
    m._export = None  # bypass the cache: the export recomputed from the storage
    return m.gaussians()


def assert_current(m: GaussianMap, before):
    """The export after a mutation: a new object, and the same arrays as an uncached export."""
    v = m.version
    g = m.gaussians()
    assert g is not before
    assert m.gaussians() is g  # cached again until the next change
    ref = fresh(m)
    assert m.version == v
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(g, f), getattr(ref, f), err_msg=f)
    return m.gaussians()


def test_export_is_cached_until_the_map_changes(rng):
    fs = frames(rng, 8)
    m = GaussianMap(cfg(prune_every=3))
    m.integrate(fs[0])
    g = m.gaussians()
    assert m.gaussians() is g and m.version == m.version
    for f in fs[1:4]:  # integrate (the 3rd integration also prunes)
        v = m.version
        m.integrate(f)
        assert m.version != v
        g = assert_current(m, g)
    m.prune()
    g = m.gaussians()
    m.remove(m.live_slots()[:10])  # remove
    assert len(m.gaussians()) == len(g) - 10
    g = assert_current(m, g)
    T = np.eye(4)
    T[:3, 3] = [0.05, -0.02, 0.0]
    m.transform_slots(m.live_slots()[:50], T)  # re-anchoring
    g = assert_current(m, g)
    m.set_appearance(m.live_slots()[:5], rgb=np.full((5, 3), 0.25))  # appearance
    g = assert_current(m, g)
    v = m.version
    m.remove(np.zeros(0, np.int64))  # a no-op keeps the cache
    assert m.version == v and m.gaussians() is g


def test_loaded_map_export_matches_saved(rng, tmp_path):
    m = GaussianMap(cfg())
    for f in frames(rng, 3):
        m.integrate(f)
    m.save(tmp_path / "m")
    back = GaussianMap.load(tmp_path / "m")
    g = back.gaussians()
    assert back.gaussians() is g and len(g) == len(m)
    back.integrate(frames(rng, 4)[3])
    assert_current(back, g)
