"""The coarse view search for goals without depth (localize/coarse_verify.py): a photo rendered from a known pose
in a synthetic tiled room is found there by the search alone and through CoarseLocalizer.search, a wrong pose
scores lower than the true one, and its options are checked by name."""
from __future__ import annotations

import math

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError
from iglnav_geo.gaussians.types import Gaussians, rgb_to_sh0
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw
from iglnav_geo.localize import coarse_verify as cv
from iglnav_geo.localize.coarse import CoarseConfig, CoarseLocalizer
from iglnav_geo.localize.types import GoalImage

ROOM = (6.0, 4.0, 2.6)
STEP = 0.05


def _room(seed: int = 0):
    """Gaussians on the floor, ceiling and walls of a ROOM box (and two boxes inside), every 0.5 m tile its own
    random colour; the embedding dict (counts at 0.1 m) the search's lattice reads."""
    rng = np.random.default_rng(seed)
    X, Y, Z = ROOM
    pts = []
    for a, b, fix, val in ((X, Y, 2, 0.0), (X, Y, 2, Z), (X, Z, 1, 0.0), (X, Z, 1, Y), (Y, Z, 0, 0.0), (Y, Z, 0, X)):
        u, v = np.meshgrid(np.arange(0, a, STEP), np.arange(0, b, STEP), indexing="ij")
        free = [k for k in range(3) if k != fix]
        p = np.zeros((u.size, 3))
        p[:, free[0]], p[:, free[1]], p[:, fix] = u.ravel(), v.ravel(), val
        pts.append(p)
    for lo, hi in (((4.2, 0.3, 0.0), (5.2, 1.0, 0.9)), ((0.4, 2.8, 0.0), (1.0, 3.6, 1.6))):  # boxes: faces
        lo, hi = np.array(lo), np.array(hi)
        g = np.stack(np.meshgrid(*[np.arange(lo[k], hi[k] + 1e-9, STEP) for k in range(3)], indexing="ij"),
                     -1).reshape(-1, 3)
        on = np.any(np.isclose(g, lo) | np.isclose(g, hi), axis=1)
        pts.append(g[on])
    P = np.concatenate(pts)
    tiles = np.floor(P / 0.5).astype(int)
    _, inv = np.unique(tiles, axis=0, return_inverse=True)
    colours = rng.uniform(0.05, 0.95, (inv.max() + 1, 3))[inv.reshape(-1)]
    n = len(P)
    g = Gaussians(means=P.astype(np.float32), quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
                  scales=np.full((n, 3), 0.035, np.float32), opacities=np.full(n, 0.95, np.float32),
                  sh=rgb_to_sh0(colours).astype(np.float32)[:, None, :])
    cell = 0.1
    idx = np.floor((P + 0.3) / cell).astype(int)
    counts = np.zeros(tuple(idx.max(0) + 1), np.int32)
    np.add.at(counts, tuple(idx.T), 1)
    emb = {"counts": counts, "features": np.zeros(counts.shape + (1,), np.float32), "origin": np.full(3, -0.3),
           "cell_size": cell, "z_bin": cell, "T_align": np.eye(4)}
    return g, emb


def _pose(x, y, z, yaw_deg, pitch_deg):
    T = np.eye(4)
    T[:3, :3] = rotation_from_pitch_yaw(math.radians(pitch_deg), math.radians(yaw_deg))
    T[:3, 3] = (x, y, z)
    return T


def _photo(g, T, cam):
    from iglnav_geo.localize.views import as_render_gaussians, render_view

    return render_view(as_render_gaussians(g), cam, T)[0]


@pytest.fixture(scope="module")
def room():
    g, emb = _room()
    cam = Camera.from_hfov(120, 90, math.radians(60.0))
    T = _pose(2.3, 1.7, 1.15, 35.0, -8.0)
    return g, emb, cam, T, _photo(g, T, cam)


def test_view_search_finds_the_rendered_pose(room):
    g, emb, cam, T, rgb = room
    r = cv.ViewVerifier().search(emb, g, rgb, [cam], top_k=5)
    top = r["T_al"][0]
    # lattice 0.7 m in x, y, refined by 0.25 m steps; heights 0.6 m apart, not refined: a layer off at most
    assert np.linalg.norm(top[:2, 3] - T[:2, 3]) <= 0.35 and abs(top[2, 3] - T[2, 3]) <= 0.65
    ang = math.degrees(math.acos(np.clip(top[:3, 2] @ T[:3, 2], -1, 1)))
    assert ang <= 15.0                                       # yaw 6 deg and pitch 10 deg apart
    assert r["score"][0] > 0.5
    assert np.all(np.diff(r["score"]) <= 1e-9)
    assert len(r["positions"]) == len(r["position_score"]) > 10


def test_a_wrong_pose_scores_lower(room):
    g, emb, cam, T, rgb = room
    c = cv.CoarseVerifyConfig()
    pts = cv.map_points(g, emb["T_align"], c.merge_m, c.min_opacity)
    here = T[:3, 3]
    elsewhere = np.array([4.5, 2.8, 1.15])
    pano, valid = cv.panoramas(*pts, np.stack([here, elsewhere]), c)
    colours, rays = cv.goal_samples(rgb, cam, c.goal_width)
    s, yaw, pitch = cv.view_scores(pano, valid, colours, rays, c.pitches_deg, c.yaw_step_deg, c.bin_deg,
                                   c.elevation_deg, c.min_coverage)
    assert s[0] > 0.5 and s[0] - s[1] > 0.2, s
    assert abs(math.degrees(yaw[0]) - 35.0) <= 3.0 + 1e-6 and abs(math.degrees(pitch[0]) + 8.0) <= 5.0 + 1e-6


def test_coarse_localizer_uses_it_without_depth(room):
    g, emb, cam, T, rgb = room
    loc = CoarseLocalizer(CoarseConfig(), weights=None)
    calls = []

    def gaussians():
        calls.append(1)
        return g
    res = loc.search(emb, GoalImage(rgb, None, cam, name="room"), gaussians=gaussians)
    assert calls == [1] and res.info["goal_kind"] == "view" and len(res.candidates) == 5
    assert np.linalg.norm(res.candidates[0].T_world_cam[:2, 3] - T[:2, 3]) <= 0.35
    assert res.bev_score.shape == emb["counts"].shape[:2] and float(res.bev_score.max()) == pytest.approx(1.0)
    # the cell of the truth scores in the upper half of the BEV map (lattice screening scores, min to max)
    i, j = np.floor((T[:2, 3] - emb["origin"][:2]) / emb["cell_size"]).astype(int)
    assert res.bev_score[i, j] >= 0.5


def test_lattice_keeps_clear_of_surfaces(room):
    _, emb, _, _, _ = room
    c = cv.CoarseVerifyConfig()
    pos = cv.lattice_positions(emb, c)
    inside = np.all((pos > 0.2) & (pos < np.array(ROOM) - 0.2), axis=1)
    assert len(pos) >= 20 and inside.all()
    z = np.unique(np.round(pos[:, 2], 3))
    assert len(z) == 3 and np.allclose(np.diff(z), 0.6)   # 0.6 m layers above the floor, below the ceiling
    assert 0.5 <= z[0] <= 0.7


def test_options_are_checked_by_name():
    with pytest.raises(ConfigError, match="lattice_m"):
        CoarseConfig.from_dict({"view": {"lattice_m": 0}})
    with pytest.raises(ConfigError, match="yaw_step_deg"):
        cv.CoarseVerifyConfig(yaw_step_deg=1.0).validate()
    assert CoarseConfig.from_dict(CoarseConfig().to_dict()) == CoarseConfig()
