"""The view search's incremental lattice (localize/coarse_verify.py, lattice_update): a growing map continues the
previous map's splat, and its panoramas equal a build from scratch (exactly when no point moved, within the
stated share of bins when points moved less than lattice_tol_m); and the search's five candidates are five
distinct places, the true one among them."""
from __future__ import annotations

import math

import numpy as np
import pytest

from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize import coarse_verify as cv
from tests.test_coarse_verify import _photo, _pose, _room


def _subset(g, keep):
    return Gaussians(means=g.means[keep], quats=g.quats[keep], scales=g.scales[keep],
                     opacities=g.opacities[keep], sh=g.sh[keep])


def _embedding(g, like):
    """The room's embedding for these Gaussians only (same grid as ``like``)."""
    idx = np.floor((np.asarray(g.means, np.float64) - like["origin"]) / like["cell_size"]).astype(int)
    counts = np.zeros(like["counts"].shape, np.int32)
    np.add.at(counts, tuple(idx.T), 1)
    return dict(like, counts=counts)


@pytest.fixture(scope="module")
def growing():
    """The room seen in three steps, whole merge cubes at a time (no cube's centre moves): the cubes of
    x < 3.2 m, then of x < 4.6 m less one box's faces, then all."""
    g, emb = _room()
    cube = np.floor(np.asarray(g.means, np.float64) / cv.CoarseVerifyConfig().merge_m) * 0.05 + 0.025
    x, y = cube[:, 0], cube[:, 1]
    box = (x > 4.15) & (x < 5.25) & (y < 1.05)
    steps = [x < 3.2, (x < 4.6) & ~box, np.ones(len(g), bool)]
    maps = [_subset(g, k) for k in steps]
    return [(m, _embedding(m, emb)) for m in maps], emb


def _full(emb, g, c):
    v = cv.ViewVerifier(cv.CoarseVerifyConfig(**dict(c.to_dict(), incremental=False)))
    return v._lattice(emb, g)


def test_incremental_lattice_equals_a_build_from_scratch(growing):
    maps, _ = growing
    c = cv.CoarseVerifyConfig()
    v = cv.ViewVerifier(c)
    reused = []
    for g, emb in maps:
        (P, C), pos, (pano, valid) = v._lattice(emb, g)
        reused.append(v.lattice_info["positions_reused"])
        (Pf, Cf), posf, (panof, validf) = _full(emb, g, c)
        assert np.array_equal(pos, posf) and np.array_equal(P, Pf)
        assert np.array_equal(valid, validf) and np.array_equal(pano, panof)   # no point moved: the same bins
        assert v.lattice_info["points"] == len(P)
    # the second map keeps most of the first one's positions, and splats only its new points there
    assert reused[0] == 0 and reused[1] > 5 and reused[2] > 5
    assert v.lattice_info["points_added"] < 0.5 * v.lattice_info["points"]


def test_points_moved_within_the_tolerance_keep_their_bins(growing):
    maps, _ = growing
    g0, e0 = maps[1]
    g1, e1 = maps[2]
    rng = np.random.default_rng(3)
    jitter = rng.uniform(-0.004, 0.004, g1.means.shape).astype(np.float32)  # < lattice_tol_m, inside a cube
    cube = np.floor(np.asarray(g1.means, np.float64) / 0.05)
    jitter[np.floor((g1.means + jitter).astype(np.float64) / 0.05) != cube] = 0.0
    moved = Gaussians(means=g1.means + jitter, quats=g1.quats, scales=g1.scales, opacities=g1.opacities, sh=g1.sh)
    c = cv.CoarseVerifyConfig(lattice_tol_m=0.005)
    v = cv.ViewVerifier(c)
    v._lattice(e0, g0)
    _, pos, (pano, valid) = v._lattice(e1, moved)
    assert v.lattice_info["positions_reused"] > 5
    _, _, (panof, validf) = _full(e1, moved, c)
    same = (valid == validf) & (np.abs(pano - panof).max(-1) < 1e-6)
    assert same.mean() >= 0.97, same.mean()   # bins whose nearest point swapped with a neighbour's
    # exact tolerance: moved points are new points, the result is the build from scratch
    v0 = cv.ViewVerifier(cv.CoarseVerifyConfig(lattice_tol_m=0.0))
    v0._lattice(e0, g0)
    _, _, (pano0, valid0) = v0._lattice(e1, moved)
    assert np.array_equal(valid0, validf) and np.array_equal(pano0, panof)


def test_incremental_search_gives_the_same_candidates(growing):
    maps, _ = growing
    g, emb = maps[2]
    cam = Camera.from_hfov(120, 90, math.radians(60.0))
    T = _pose(2.3, 1.7, 1.15, 35.0, -8.0)
    rgb = _photo(g, T, cam)
    v = cv.ViewVerifier()
    for gm, em in maps[:2]:
        v.prepare(em, gm)
    r = v.search(emb, g, rgb, [cam], top_k=5)
    ref = cv.ViewVerifier(cv.CoarseVerifyConfig(incremental=False)).search(emb, g, rgb, [cam], top_k=5)
    assert np.allclose(r["T_al"], ref["T_al"]) and np.allclose(r["score"], ref["score"])


@pytest.mark.parametrize("pose", [(2.3, 1.7, 1.15, 35.0, -8.0), (4.6, 2.9, 1.4, 200.0, 5.0),
                                  (1.3, 1.1, 0.9, -60.0, 12.0)])
def test_the_true_place_is_among_five_distinct_candidates(growing, pose):
    g, emb = growing[0][2]
    cam = Camera.from_hfov(120, 90, math.radians(60.0))
    T = _pose(*pose)
    c = cv.CoarseVerifyConfig()
    r = cv.ViewVerifier(c).search(emb, g, _photo(g, T, cam), [cam], top_k=5)
    xy = r["T_al"][:, :2, 3]
    assert len(xy) == 5
    gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(5, 1)]
    assert gaps.min() > c.top_nms_m   # five places, not one place five times
    # within one lattice half-step (0.35 m) in the ground plane and 0.4 m in height (layers 0.6 m apart)
    err = np.linalg.norm(xy - T[:2, 3], axis=1)
    k = int(np.argmin(err))
    assert err[k] <= 0.35 and abs(r["T_al"][k, 2, 3] - T[2, 3]) <= 0.4, (err, r["T_al"][:, :3, 3])
