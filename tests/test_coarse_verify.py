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
    # lattice 0.7 m in x, y and 0.6 m in height, refined by 0.35 m / 0.3 m steps (halved once); the tiles are
    # 0.5 m squares, so height and pitch trade off: within one height step
    assert np.linalg.norm(top[:2, 3] - T[:2, 3]) <= 0.3 and abs(top[2, 3] - T[2, 3]) <= 0.35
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


def _reference_panorama(points, colours, position, c):
    """Per-bin nearest point by numpy (the splat kernel's definition, exact arctan2 / arcsin)."""
    NE, NA = cv.panorama_shape(c)
    b = math.radians(c.bin_deg)
    d = points.astype(np.float64) - position
    r = np.linalg.norm(d, axis=1)
    ok = (r > 1e-3) & (r < c.max_range_m)
    d, r, col = d[ok], r[ok], colours[ok]
    az = np.floor((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / b).astype(int) % NA
    el = np.floor((np.arcsin(d[:, 2] / r) + math.radians(c.elevation_deg)) / b).astype(int)
    inb = (el >= 0) & (el < NE)
    key, r, col = el[inb] * NA + az[inb], r[inb], col[inb]
    order = np.lexsort((r, key))
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    pano, valid = np.zeros((NE * NA, 3)), np.zeros(NE * NA, bool)
    pano[key[order][first]], valid[key[order][first]] = col[order][first], True
    return pano.reshape(NE, NA, 3), valid.reshape(NE, NA)


def test_panorama_kernel_matches_the_nearest_point_per_bin(room):
    g, emb, _, T, _ = room
    c = cv.CoarseVerifyConfig()
    pts = cv.map_points(g, emb["T_align"], c.merge_m, c.min_opacity)
    pos = np.array([T[:3, 3], [4.5, 2.8, 1.15]])
    pano, valid = cv.panoramas(*pts, pos, c)
    for i in range(2):
        rp, rv = _reference_panorama(*pts, pos[i], c)
        # the kernel bins by a polynomial arctan2 (error < 1e-5 rad): points on a bin edge may fall either side
        assert (valid[i] == rv).mean() >= 0.985 and valid[i].mean() > 0.6
        both = valid[i] & rv
        assert np.isclose(pano[i][both], rp[both], atol=1e-5).all(-1).mean() >= 0.98


def test_ncc_kernel_matches_numpy(room):
    g, emb, cam, T, rgb = room
    c = cv.CoarseVerifyConfig()
    pts = cv.map_points(g, emb["T_align"], c.merge_m, c.min_opacity)
    pano, valid = cv.panoramas(*pts, T[None, :3, 3], c)
    colours, rays = cv.goal_samples(rgb, cam, c.goal_width)
    s, yaw, pitch = cv.view_scores(pano, valid, colours, rays, [-10.0], 3.0, c.bin_deg, c.elevation_deg, 0.0,
                                   (math.radians(36.0), 1e-3))
    # the same view by hand: the photo's rays turned to pitch -10, yaw 36 deg, looked up in the panorama
    ra = rays @ rotation_from_pitch_yaw(math.radians(-10.0), math.radians(36.0)).T
    b = math.radians(c.bin_deg)
    NE, NA = cv.panorama_shape(c)
    az = np.floor((np.arctan2(ra[:, 1], ra[:, 0]) + math.pi) / b).astype(int) % NA
    el = np.floor((np.arcsin(np.clip(ra[:, 2], -1, 1)) + math.radians(c.elevation_deg)) / b).astype(int)
    m = valid[0][el, az]
    a, e = pano[0][el, az][m].astype(np.float64), colours[m].astype(np.float64)
    a, e = a - a.mean(0), e - e.mean(0)
    ref = (a * e).sum() / math.sqrt((a * a).sum() * (e * e).sum())
    assert math.degrees(yaw[0]) == pytest.approx(36.0) and math.degrees(pitch[0]) == pytest.approx(-10.0)
    assert s[0] == pytest.approx(ref, abs=1e-3) and s[0] > 0.5


def test_height_refinement_finds_a_camera_between_layers(room):
    g, emb, cam, _, _ = room
    T = _pose(2.3, 1.7, 1.45, 35.0, -8.0)   # half-way between the 1.2 m and 1.8 m layers
    rgb = _photo(g, T, cam)
    # the 0.7 m lattice puts a position 0.15 m from the camera's ground point: the height search alone
    r = cv.ViewVerifier(cv.CoarseVerifyConfig(lattice_m=0.7, refine_z_m=0.3, refine_m=0.35, refine_rounds=2)).search(
        emb, g, rgb, [cam], top_k=5)
    top = r["T_al"][0]
    assert np.linalg.norm(top[:2, 3] - T[:2, 3]) <= 0.3 and abs(top[2, 3] - T[2, 3]) <= 0.2, top[:3, 3]
    # the default 0.5 m lattice (the nearest positions 0.29 m from the camera's ground point): its best two
    # refinements end 0.58 and 0.45 m off, at the right height; within 0.6 m / 0.2 m
    r = cv.ViewVerifier().search(emb, g, rgb, [cam], top_k=5)
    err = np.linalg.norm(r["T_al"][:, :2, 3] - T[:2, 3], axis=1)
    assert err[0] <= 0.6 and abs(r["T_al"][0, 2, 3] - T[2, 3]) <= 0.2, \
        r["T_al"][:, :3, 3]


def test_a_small_map_gets_a_finer_lattice(room):
    _, emb, _, _, _ = room
    coarse = cv.lattice_positions(emb, cv.CoarseVerifyConfig(lattice_m=1.4, lattice_z_m=1.2))
    fine = cv.lattice_positions(emb, cv.CoarseVerifyConfig(lattice_m=1.4, lattice_z_m=1.2, min_positions=60))
    assert len(coarse) < 60 <= len(fine)
    assert np.allclose(np.diff(np.unique(np.round(fine[:, 0], 3))), 0.7)


def test_a_map_without_opaque_gaussians_gives_no_candidate(room):
    g, emb, cam, _, rgb = room
    faint = Gaussians(means=g.means, quats=g.quats, scales=g.scales, opacities=np.full(len(g), 0.1, np.float32),
                      sh=g.sh)
    r = cv.ViewVerifier().search(emb, faint, rgb, [cam], top_k=5)
    assert r["T_al"].shape == (0, 4, 4) and r["views"] == 0   # CoarseLocalizer.search falls back on this


def test_the_lattice_is_reused_for_an_unchanged_map_and_rebuilt_for_a_changed_one(room):
    g, emb, _, _, _ = room
    v = cv.ViewVerifier()
    first = v._lattice(emb, g)
    copy = Gaussians(means=g.means.copy(), quats=g.quats, scales=g.scales, opacities=g.opacities, sh=g.sh)
    same = v._lattice(dict(emb, counts=emb["counts"].copy()), copy)[2]   # same content: nothing splatted again
    assert v.lattice_info["positions_splatted"] == 0 and v.lattice_info["points_added"] == 0
    assert all(np.array_equal(a, b) for a, b in zip(same, first[2]))
    moved = Gaussians(means=g.means + np.float32([0.2, 0.0, 0.0]), quats=g.quats, scales=g.scales,
                      opacities=g.opacities, sh=g.sh)
    again = v._lattice(emb, moved)
    assert v.lattice_info["positions_splatted"] == len(again[1])   # every point moved: every position again
    assert not np.array_equal(again[2][1], first[2][1])
