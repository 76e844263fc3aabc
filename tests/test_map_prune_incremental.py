"""GaussianMap.prune counts neighbours only for new density candidates and those next to a voxel removed since
the last prune (``_dens_ok``). These tests hold it to the full rule: at every prune it removes exactly the
Gaussians that counting all 26 neighbours of every candidate would remove, through removals, evictions and moves
between prunes."""
from __future__ import annotations

import numpy as np
import pytest

import open3d  # noqa: F401

from iglnav_geo.gaussians.embedding import pack_voxel_keys  # noqa: E402
from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig, _disc_axis  # noqa: E402
from iglnav_geo.gaussians.types import Gaussians  # noqa: E402
from iglnav_geo.geometry.se3 import quat_wxyz_to_rot  # noqa: E402

VS = 0.04
OFFS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)])


def cfg(**kw):
    base = dict(voxel_size=VS, feature_dim=4, weights=None, align="world", density_min_age=0, prune_every=1000,
                density_min_neighbors=2, min_opacity=0.05)
    base.update(kw)
    return GaussianMapConfig(**base)


def batch(keys, opac=None, rng=None):
    """One Gaussian at the centre of each voxel ``keys`` (so no two share a voxel)."""
    n = len(keys)
    means = ((np.asarray(keys, np.float64) + 0.5) * VS).astype(np.float32)
    op = np.full(n, 0.9, np.float32) if opac is None else np.asarray(opac, np.float32)
    feat = np.zeros((n, 4), np.float32) if rng is None else rng.random((n, 4)).astype(np.float32)
    return Gaussians.from_rgb(means, np.tile(np.float32([1, 0, 0, 0]), (n, 1)), np.full((n, 3), 0.01, np.float32),
                              op, np.full((n, 3), 0.5, np.float32), feat)


def expected_removals(m: GaussianMap) -> set:
    """The full rule, from the map's arrays alone: opacity first, then every candidate's 26 neighbours counted."""
    c = m.config
    live = np.flatnonzero(m.active[:m._n])
    low = live[m.opac[live] < c.min_opacity]
    live = live[m.opac[live] >= c.min_opacity]
    occupied = pack_voxel_keys(m.voxel_key[live])
    cand = live[(m.weight[live] <= 1.0) & (m.last_seen[live] <= m.frames - 1 - c.density_min_age)]
    nb = pack_voxel_keys((m.voxel_key[cand][:, None, :] + OFFS[None]).reshape(-1, 3))
    cnt = np.isin(nb, occupied).reshape(len(cand), 26).sum(1)
    return set(low.tolist()) | set(cand[cnt < c.density_min_neighbors].tolist())


def prune_checked(m: GaussianMap) -> dict:
    want = expected_removals(m)
    before = set(m.live_slots().tolist())
    info = m.prune()
    gone = before - set(m.live_slots().tolist())
    assert gone == want
    assert info["pruned_opacity"] + info["pruned_density"] == len(want)
    return info


def test_a_checked_voxel_is_counted_again_when_a_neighbour_goes():
    m = GaussianMap(cfg())
    # voxel (0,0,0) with exactly two neighbours: (1,0,0) and (0,1,0)
    m.insert(batch([(0, 0, 0), (1, 0, 0), (0, 1, 0)]))
    m.frames += 1
    assert prune_checked(m) == {"pruned_opacity": 0, "pruned_density": 0}   # each has 2 neighbours: kept
    centre = m.live_slots()[(m.voxel_key[m.live_slots()] == 0).all(1)]
    assert m._dens_ok[centre].all()                                          # the check is remembered
    a = m.live_slots()[(m.voxel_key[m.live_slots()] == [1, 0, 0]).all(1)]
    m.remove(a)                                                               # now every one has 1 neighbour
    m.frames += 1
    info = prune_checked(m)
    assert info["pruned_density"] == 2 and len(m) == 0


def test_a_move_counts_as_a_removal():
    m = GaussianMap(cfg())
    m.insert(batch([(0, 0, 0), (1, 0, 0), (0, 1, 0), (10, 0, 0), (11, 0, 0), (10, 1, 0)]))  # two triangles
    m.frames += 1
    prune_checked(m)
    assert len(m) == 6
    # move (11,0,0) far away: the cluster at x = 10 loses a neighbour (a remove plus an insert inside the map)
    s = m.live_slots()[(m.voxel_key[m.live_slots()] == [11, 0, 0]).all(1)]
    T = np.eye(4)
    T[0, 3] = 2.0
    m.transform_slots(s, T)
    m.frames += 1
    assert prune_checked(m)["pruned_density"] == 3   # the two left behind and the moved one, alone at x = 60
    assert len(m) == 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_incremental_prune_matches_the_full_count_over_many_prunes(seed):
    rng = np.random.default_rng(seed)
    m = GaussianMap(cfg(max_gaussians=1500, min_opacity=0.05))
    for step in range(25):
        # a sparse random cloud: many voxels with 0-3 neighbours, some low-opacity ones, some re-observed
        keys = np.unique(rng.integers(-6, 7, (rng.integers(50, 300), 3)), axis=0)
        m.insert(batch(keys, opac=rng.choice([0.01, 0.5, 0.9], len(keys), p=[0.05, 0.45, 0.5]), rng=rng))
        m.frames += 1
        live = m.live_slots()
        if step % 3 == 1 and len(live):                     # removals between prunes
            m.remove(rng.choice(live, min(len(live), rng.integers(1, 40)), replace=False))
        if step % 5 == 2 and len(m.live_slots()):            # a re-anchoring move of a few Gaussians
            s = rng.choice(m.live_slots(), 20)
            T = np.eye(4)
            T[:3, 3] = rng.normal(0, 0.1, 3)
            m.transform_slots(s, T)
        m.enforce_budget()
        if step % 2 == 0:
            prune_checked(m)
    assert m.stats["pruned_density"] > 20 and m.stats["evicted"] > 0


def test_many_removals_fall_back_to_a_full_count():
    m = GaussianMap(cfg())
    keys = np.array([(i, j, 0) for i in range(40) for j in range(40)])
    m.insert(batch(keys))
    m.frames += 1
    prune_checked(m)
    live = m.live_slots()
    m.remove(live[::2])                              # more removals than candidates are left: all recounted
    m.frames += 1
    prune_checked(m)


def test_disc_axis_is_the_third_rotation_column():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(500, 4))
    np.testing.assert_array_equal(_disc_axis(q), quat_wxyz_to_rot(q)[:, :, 2])
    from iglnav_geo.errors import PoseError

    with pytest.raises(PoseError):
        _disc_axis(np.zeros((2, 4)))


def test_removals_between_prunes_are_bounded_and_still_recounted():
    m = GaussianMap(cfg())
    m.insert(batch(np.array([(i, j, 0) for i in range(40) for j in range(40)] + [(0, 0, 5)])))
    m.frames += 1
    prune_checked(m)                                  # the lone voxel at z = 5 goes, the sheet stays
    T = np.eye(4)
    T[2, 3] = 2 * VS
    for _ in range(3):                                # re-anchor everything: 3 x 1600 removals, no prune between
        m.transform_slots(m.live_slots(), T)
    assert m._n_removed <= max(m._n, 1024)
    live = m.live_slots()
    k = m.voxel_key[live]
    m.remove(live[(k[:, 0] % 2 == 1) | (k[:, 1] % 2 == 1)])  # leaves a lattice of isolated voxels
    m.frames += 1
    assert prune_checked(m)["pruned_density"] == 400 and len(m) == 0
