"""Coarse 5-DoF search: a kernel cut from the scene itself is found at its own pose and direction (every level),
the FFT and sparse fast paths equal direct convolution, the cascade agrees with the full search, real 7-Scenes
goals, and the CLI's bad inputs."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from iglnav_geo.cli import main
from iglnav_geo.localize import coarse as co
from iglnav_geo.localize.types import GoalImage
from iglnav_geo.networks.coarse_heads import CoarseHeads

VOXEL = 0.2


def _scene(rng, shape=(24, 24, 12), C=16, density=0.12):
    counts = (rng.random(shape) < density).astype(np.int32) * 2
    feats = rng.dirichlet(np.full(C, 0.3), size=shape).astype(np.float32)
    feats[counts == 0] = 0
    return {"features": feats, "counts": counts, "origin": np.zeros(3), "cell_size": VOXEL, "z_bin": VOXEL,
            "T_align": np.eye(4)}


def _cut(emb, p, d, L):
    """Goal points in the camera frame of a camera at voxel p looking along d: the scene's own occupied voxels
    inside the kernel ball (surface), its empty ones (free space)."""
    from iglnav_geo.geometry.icosphere import rotation_from_direction

    h = L // 2
    R = rotation_from_direction(d)
    cam = (np.asarray(p) + 0.5) * VOXEL
    idx = np.argwhere(np.ones(emb["counts"].shape, bool))
    off = idx - np.asarray(p)
    ball = (np.linalg.norm(off, axis=1) <= h - 0.5) & np.any(off != 0, axis=1)
    idx = idx[ball]
    occ = emb["counts"][tuple(idx.T)] > 0
    pc = ((idx + 0.5) * VOXEL - cam) @ R  # world offset -> camera frame (R^T x)
    return [{"points": pc[occ], "features": emb["features"][tuple(idx[occ].T)], "weights": np.ones(occ.sum()),
             "free": pc[~occ], "hfov": 1.0, "kind": "depth"}]


@pytest.mark.parametrize("level", [1, 2, 3, pytest.param(4, marks=pytest.mark.slow)])
def test_kernel_cut_from_scene_found_at_own_pose_and_direction(level):
    rng = np.random.default_rng(level)
    emb = _scene(rng)
    p = (12, 11, 6)
    emb["counts"][p] = 0
    L = 11
    # the correlation's own answer (verify=0: the verification re-ranks and moves poses, tested apart)
    cfg = co.CoarseConfig(level=level, voxel=VOXEL, kernel_size=L, method="fft", top_k=3, pitch_band_deg=(-90, 90),
                          verify=0)
    loc = co.CoarseLocalizer(cfg, weights=None)
    n_true = int(rng.integers(len(loc.dirs)))
    d = loc.dirs[n_true]
    goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name=f"cut-{level}")
    res = loc.search(emb, goal, hypotheses=_cut(emb, p, d, L))
    best = res.candidates[0]
    assert np.allclose([best.x, best.y, best.z], (np.array(p) + 0.5) * VOXEL, atol=1e-9)
    from iglnav_geo.geometry.icosphere import pitch_yaw_to_direction

    found = pitch_yaw_to_direction(best.pitch, best.yaw)
    n_found = int(np.argmax(loc.dirs @ found))
    if n_found != n_true:
        # at fine levels two directions can voxelize to kernels that score exactly alike at the truth's voxel (a
        # tie no search can break): then the direct convolution must give the found direction the truth's score
        heads = loc.heads(emb["features"].shape[-1])
        K, _ = co.voxelize_kernels(_cut(emb, p, d, L)[0], loc.dirs[[n_true, n_found]], VOXEL, L, heads)
        with torch.no_grad():
            A = co.correlate_direct(co.scene_tensor(co.scene_grid(emb, VOXEL), heads), K)
        s_true, s_found = (float(A[i][p]) for i in (0, 1))
        assert s_found == pytest.approx(s_true, rel=1e-6), (n_true, n_found, s_true, s_found)
        d = loc.dirs[n_found]
    assert math.degrees(math.acos(min(1.0, float(found @ d)))) < 1e-6
    # the pose matrix is the roll-free camera at that direction
    assert np.allclose(best.T_world_cam[:3, 2], d, atol=1e-9)
    assert res.bev_score.shape == emb["counts"].shape[:2]
    assert res.bev_score.max() == pytest.approx(1.0)


def test_fft_and_sparse_paths_equal_direct_convolution():
    rng = np.random.default_rng(0)
    emb = _scene(rng, (18, 16, 10))
    grid = co.scene_grid(emb, VOXEL)
    heads = CoarseHeads(16)
    torch.nn.init.normal_(heads.f1.mlp[-1].weight, std=0.3)  # non-trivial heads: not only the base projection
    torch.nn.init.normal_(heads.f2.mlp[-1].weight, std=0.3)
    with torch.no_grad():
        S = co.scene_tensor(grid, heads)
    dirs = co.search_directions(1)
    hyp = {"points": rng.normal(size=(400, 3)), "features": rng.dirichlet(np.ones(16), 400),
           "weights": np.ones(400), "free": rng.normal(size=(200, 3)) * 0.4}
    K, _ = co.voxelize_kernels(hyp, dirs, VOXEL, 9, heads)
    ref = co.correlate_direct(S, K)
    fft = co._FFTCorrelator(chunk=7)(S, K, None)
    assert (fft - ref).abs().max().item() <= 1e-4
    z = np.arange(2, 7)
    ref2 = co.correlate_direct(S, K, "pillar", z)
    assert (ref2 - ref[..., 2:7]).abs().max().item() <= 1e-4  # height folded into channels = the 3-D correlation
    fft2 = co._FFTCorrelator()(S, K, None, "pillar", z)
    assert (fft2 - ref2).abs().max().item() <= 1e-4
    pos = np.stack([rng.integers(0, n, 50) for n in S.shape[1:]], 1)
    sp = co.score_at(S, K, pos)
    assert (sp - ref[:, pos[:, 0], pos[:, 1], pos[:, 2]]).abs().max().item() <= 1e-4
    assert ref.abs().max().item() > 1.0  # the comparison is not between zeros


def _room(rng, C=16):
    """A structured scene on the 0.2 m grid: floor, four walls and a few boxes, each surface a colour with a
    random texture."""
    shape = (32, 28, 13)
    counts = np.zeros(shape, np.int32)
    feats = np.zeros(shape + (C,), np.float32)

    def put(sl):
        counts[sl] = 3
        feats[sl] = rng.dirichlet(np.full(C, 0.3))  # the surface's colour

    put(np.s_[:, :, 0])
    put(np.s_[0, :, :])
    put(np.s_[-1, :, :])
    put(np.s_[:, 0, :])
    put(np.s_[:, -1, :])
    for _ in range(7):
        x, y = rng.integers(2, 26), rng.integers(2, 22)
        w, d, h = rng.integers(2, 6, 3)
        put(np.s_[x:x + w, y:y + d, 1:1 + h])
    # texture: half the voxels take a random colour of their own (a wall is not one flat colour)
    tex = (rng.random(shape) < 0.5) & (counts > 0)
    feats[tex] = rng.dirichlet(np.full(C, 0.3), size=int(tex.sum()))
    return {"features": feats, "counts": counts, "origin": np.zeros(3), "cell_size": VOXEL, "z_bin": VOXEL,
            "T_align": np.eye(4)}


def _room_goal(emb, p, d, L):
    """The room seen from voxel p along d: the first occupied voxel along each ray (surface) and the voxels
    before it (free space), in the camera frame."""
    from iglnav_geo.geometry.icosphere import rotation_from_direction

    R = rotation_from_direction(d)
    cam = (np.asarray(p) + 0.5) * VOXEL
    u, v = np.meshgrid(np.linspace(-0.6, 0.6, 60), np.linspace(-0.45, 0.45, 45))
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    surf, free = [], []
    t = np.arange(0.05, (L // 2) * VOXEL, 0.05)
    for r in rays:
        pts = cam + (t[:, None] * r) @ R.T
        idx = np.floor(pts / VOXEL).astype(int)
        inside = np.all((idx >= 0) & (idx < emb["counts"].shape), 1)
        hit = np.flatnonzero(inside & (emb["counts"][tuple(np.clip(idx, 0, np.array(emb["counts"].shape) - 1).T)]
                                       > 0))
        if len(hit):
            surf.append((t[hit[0]] * r, emb["features"][tuple(idx[hit[0]])]))
            free += [tt * r for tt in t[:hit[0]]]
    P = np.array([s[0] for s in surf])
    return [{"points": P, "features": np.array([s[1] for s in surf]), "weights": np.ones(len(P)),
             "free": np.array(free).reshape(-1, 3), "hfov": 1.0, "kind": "depth"}]


@pytest.mark.slow
def test_cascade_agrees_with_full_search_and_reuses_transforms():
    rng = np.random.default_rng(5)
    emb = _room(rng)
    out = {}
    hits = 0
    from scipy.ndimage import binary_dilation

    clear = ~binary_dilation(emb["counts"] > 0, iterations=2)
    cand = np.argwhere(clear)
    loc_dirs = co.search_directions(2)
    trials = 0
    while trials < 3:
        p = tuple(int(v) for v in cand[rng.integers(len(cand))])
        d = loc_dirs[int(rng.integers(len(loc_dirs)))]
        hyps = _room_goal(emb, p, d, 21)
        if len(hyps[0]["points"]) < 1500:  # a view of mostly nothing: not a fair goal
            continue
        trials += 1
        for method in ("fft", "cascade"):
            loc = co.CoarseLocalizer(co.CoarseConfig(level=2, kernel_size=21, method=method), weights=None)
            goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="room")
            r1 = loc.search(emb, goal, hypotheses=hyps)
            r2 = loc.search(emb, goal, hypotheses=hyps)
            assert r2.info["kernel_transforms_cached"]
            assert r2.candidates[0].score == pytest.approx(r1.candidates[0].score, abs=1e-5)
            out[method] = r1.candidates[0]
        a, b = out["fft"], out["cascade"]
        assert b.score <= a.score + 1e-4  # the cascade scores exactly, a subset of the voxels
        assert np.linalg.norm([a.x - (p[0] + 0.5) * VOXEL, a.y - (p[1] + 0.5) * VOXEL]) < 0.5
        # the scene spread (scene_blur) makes neighbouring voxels score alike, so the cascade may pick a
        # neighbour of the full search's best voxel: it must be as near the truth and score within 10%
        hits += (np.linalg.norm([b.x - (p[0] + 0.5) * VOXEL, b.y - (p[1] + 0.5) * VOXEL]) < 0.5
                 and b.score >= a.score - 0.1 * abs(a.score))
    assert hits == 3


def test_goals_without_depth_or_intrinsics_search_hypotheses():
    from iglnav_geo.geometry.camera import Camera

    rng = np.random.default_rng(1)
    emb = _scene(rng, (20, 20, 10))
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    cfg = co.CoarseConfig(level=1, kernel_size=11, hfov_hypotheses_deg=(50.0, 90.0))
    loc = co.CoarseLocalizer(cfg, weights=None)
    r = loc.search(emb, GoalImage(rgb, None, None, name="nocam"))
    assert r.info["goal_kind"] == "frustum" and len(r.info["hfov_hypotheses_deg"]) == 2
    assert r.info["kernels"] == 2 * len(loc.dirs) and 1 <= len(r.candidates) <= cfg.top_k
    r = loc.search(emb, GoalImage(rgb, np.full((48, 64), 1.5, np.float32), Camera.from_hfov(64, 48, 1.2), name="d"))
    assert r.info["goal_kind"] == "depth" and len(r.info["hfov_hypotheses_deg"]) == 1
    with pytest.raises(co.CameraError):
        loc.search(emb, GoalImage(rgb, None, Camera.from_hfov(80, 48, 1.2), name="bad"))
    with pytest.raises(co.DataError):
        loc.search(emb, GoalImage(np.zeros((0, 0, 3), np.uint8), name="empty"))
    with pytest.raises(co.ConfigError):
        co.CoarseConfig(level=5).validate()
    with pytest.raises(co.ConfigError):
        co.search_directions(1, (89.0, 89.5))


@pytest.mark.shared_data
@pytest.mark.slow
def test_7scenes_goal_found_within_1m(shared_data):
    from iglnav_geo.data import open_dataset
    from iglnav_geo.pipelines.eval_localization import EvalConfig, MapContext, build_map, coarse_stage, \
        goal_from_frame, score_goal

    ds = open_dataset(shared_data / "7scenes-redkitchen")
    gmap = build_map([ds[i] for i in range(90, 210, 5) if abs(i - 145) > 10], EvalConfig())
    ctx = MapContext(gmap, gmap.embedding(), "7scenes", [])
    goal, T = goal_from_frame(ds[145], "frame-145")
    err = score_goal(coarse_stage(ctx, goal, T, {"coarse": {"level": 2}, "coarse_weights": None}), T)
    assert err["position_error_m"] < 1.0 and err["direction_error_deg"] < 30.0


# ------------------------------------------------------------------------------------------------ CLI
@pytest.fixture
def map_dir(tmp_path):
    rng = np.random.default_rng(2)
    emb = _scene(rng, (20, 20, 10))
    d = tmp_path / "m"
    d.mkdir()
    np.savez(d / "embedding.npz", **emb)
    from iglnav_geo.gaussians.ply import save_ply
    from iglnav_geo.gaussians.types import Gaussians

    n = 200  # map.ply: the no-depth goal's view search reads it (this scene has no free lattice position)
    save_ply(d / "map.ply", Gaussians(means=rng.uniform(0, 4, (n, 3)).astype(np.float32),
                                      quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
                                      scales=np.full((n, 3), 0.05, np.float32), opacities=np.full(n, 0.9, np.float32),
                                      sh=rng.normal(0, 0.5, (n, 1, 3)).astype(np.float32)))
    import cv2

    cv2.imwrite(str(tmp_path / "goal.png"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    (tmp_path / "cam.json").write_text(json.dumps({"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 32,
                                                   "cy": 24}))
    (tmp_path / "badcam.json").write_text(json.dumps({"width": 80, "height": 48, "fx": 50, "fy": 50, "cx": 40,
                                                      "cy": 24}))
    (tmp_path / "empty.png").write_bytes(b"")
    np.save(tmp_path / "small_depth.npy", np.ones((3, 3), np.float32))      # not the photo's size
    np.save(tmp_path / "object_depth.npy", np.array([{"a": 1}], dtype=object))  # a pickle, never loaded
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    (tmp_path / "nomap").mkdir()
    return tmp_path


def test_cli_localize_coarse_writes_candidates(map_dir, capsys):
    out = map_dir / "c.json"
    rc = main(["localize-coarse", str(map_dir / "m"), "--goal-rgb", str(map_dir / "goal.png"), "--goal-camera",
               str(map_dir / "cam.json"), "--level", "1", "--kernel-size", "11", "--weights", "none", "--out",
               str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    assert 1 <= len(r["candidates"]) <= 5 and np.array(r["bev_score"]).shape == (20, 20)


@pytest.mark.parametrize("args,what", [
    (["--goal-rgb", "{d}/empty.png"], "empty"),
    (["--goal-rgb", "{d}/junk.png"], "junk"),
    (["--goal-rgb", "{d}/goal.png", "--goal-camera", "{d}/badcam.json"], "camera"),
    (["--goal-rgb", "{d}/goal.png", "--level", "0"], "level"),
    (["--goal-rgb", "{d}/goal.png", "--level", "5"], "level"),
    (["--goal-rgb", "{d}/goal.png", "--pitch-band", "10:-10"], "pitch"),
    (["--goal-rgb", "{d}/goal.png", "--pitch-band", "89:89.5", "--level", "1"], "pitch"),
    (["--goal-rgb", "{d}/goal.png", "NOMAP"], "embedding"),
    (["--goal-rgb", "{d}/goal.png", "--goal-depth", "{d}/small_depth.npy"], "depth"),
    (["--goal-rgb", "{d}/goal.png", "--goal-depth", "{d}/object_depth.npy"], "depth"),
])
def test_cli_bad_inputs_one_line_exit_2_no_output(map_dir, capsys, args, what):
    out = map_dir / "c.json"
    mdir = str(map_dir / "m")
    args = [a.format(d=map_dir) for a in args]
    if "NOMAP" in args:
        args.remove("NOMAP")
        mdir = str(map_dir / "nomap")
    rc = main(["localize-coarse", mdir, *args, "--weights", "none", "--kernel-size", "11", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and len(err.splitlines()) == 1, err
    assert what in err.lower() or what in ("junk", "empty")
    assert not out.exists()


def test_cli_eval_bad_inputs(tmp_path, capsys):
    out = tmp_path / "r.json"
    for extra in (["--level", "7"], ["--pitch-band", "40:-40"], ["--stage", "nope"]):
        rc = main(["eval-localization", str(tmp_path), "--out", str(out), *extra])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and err.startswith("error: ") and len(err.splitlines()) == 1, err
        assert not out.exists()


def test_height_band_spread_scene_and_ball_kernels():
    """camera_z_band keeps candidates in the band; with scene_blur and kernel_ball the cut kernel is still found
    at its own pose; the spread scene changes only empty voxels, by at most blur times a hit."""
    rng = np.random.default_rng(7)
    emb = _scene(rng)
    p = (12, 11, 6)
    emb["counts"][p] = 0
    L = 11
    goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="band")
    base = dict(level=1, voxel=VOXEL, kernel_size=L, method="fft", pitch_band_deg=(-90, 90), verify=0)
    loc = co.CoarseLocalizer(co.CoarseConfig(**base, scene_blur=0.5, kernel_ball=True), weights=None)
    d = loc.dirs[3]
    res = loc.search(emb, goal, hypotheses=_cut(emb, p, d, L))
    assert np.allclose([res.candidates[0].x, res.candidates[0].y, res.candidates[0].z],
                       (np.array(p) + 0.5) * VOXEL, atol=1e-9)
    for method in ("fft", "cascade"):
        cfg = co.CoarseConfig(**{**base, "method": method}, camera_z_band=(0.25, 0.55), top_k=5)
        r = co.CoarseLocalizer(cfg, weights=None).search(emb, goal, hypotheses=_cut(emb, p, d, L))
        assert r.candidates and all(0.25 <= c.z <= 0.55 for c in r.candidates)  # layers 1 and 2 (0.3, 0.5 m)
    grid = co.scene_grid(emb, VOXEL)
    heads = CoarseHeads(16)
    with torch.no_grad():
        S0, S1 = co.scene_tensor(grid, heads), co.scene_tensor(grid, heads, 0.5)
    occ = torch.from_numpy(grid["occ"])
    assert torch.equal(S0[:, occ], S1[:, occ]) and torch.equal(S0[-1], S1[-1])
    assert float(S1[0][~occ].max()) <= 0.5 + 1e-6 and float(S1[0][~occ].max()) > 0
    with pytest.raises(co.ConfigError):
        co.CoarseConfig(camera_z_band=(2.0, 1.0)).validate()


def test_free_samples_keep_off_the_goal_surface():
    """A floor seen at a grazing angle: free samples along the rays end free_margin voxels from any surface point
    (without the margin, the last samples of grazing rays lie in the floor's own voxel)."""
    from scipy.spatial import cKDTree

    from iglnav_geo.geometry.camera import Camera

    cam = Camera.from_hfov(128, 96, 1.2)
    v = np.arange(96)[:, None] + 0.5 - cam.cy
    floor = 1.2 * cam.fy / np.maximum(v, 1e-6)
    depth = np.where((v > 0) & (floor < 2.5), floor, 2.5).repeat(128, 1).astype(np.float32)  # floor, wall at 2.5 m
    rgb = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    goal = GoalImage(rgb, depth, cam, name="floor")
    for margin in (0.0, 1.5):
        cfg = co.CoarseConfig(free_margin=margin)
        hyp = co.goal_hypotheses(goal, co.CoarseLocalizer(cfg, weights=None).predictor, cfg)[0]
        dist = cKDTree(hyp["points"]).query(hyp["free"])[0]
        if margin:
            assert len(hyp["free"]) > 0 and dist.min() >= margin * cfg.voxel - 1e-9
        else:
            assert dist.min() < 1.5 * cfg.voxel  # the grazing samples the margin removes


def test_verification_ranks_the_truth_first():
    """The render-free verification at the map's own cell: at its true pose the room's own view scores 1 (every
    point on a map surface of its own colour), and the same view from places 1-2 m away in the same room scores
    less."""
    from iglnav_geo.geometry.icosphere import pitch_yaw_to_direction, rotation_from_pitch_yaw

    rng = np.random.default_rng(3)
    emb = _room(rng)
    p = np.array([14, 12, 6])
    pitch, yaw = math.radians(-7.0), math.radians(33.0)
    hyp = _room_goal(emb, p, pitch_yaw_to_direction(pitch, yaw), 31)[0]
    cfg = co.CoarseConfig()
    vg = co.verify_grid(emb, cfg.verify_sigma)
    vh = co.verify_points(hyp, 1e-3, 4000)  # unmerged: each point keeps its own voxel's colour
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = rotation_from_pitch_yaw(pitch, yaw)
    T[:, :3, 3] = (p + 0.5) * VOXEL + np.array([[0, 0, 0], [1.0, 0, 0], [0, -1.2, 0], [-1.5, 1.0, 0], [1.0, 1.6, 0]])
    s = co.verify_pose_scores(vg, vh, T[:, :3, :3], T[:, :3, 3], cfg.verify_sigma, cfg.verify_colour_power)
    assert s[0] == pytest.approx(1.0, abs=1e-6)
    assert s[0] > s[1:].max() + 0.1


def test_local_pose_search_undoes_the_search_discretisation():
    """From a candidate 0.15 m and 7 deg off (what the search's voxel and direction steps leave), the
    verification's local search comes back within 0.1 m and 5 deg of the true pose and scores higher."""
    from iglnav_geo.geometry.icosphere import pitch_yaw_to_direction, rotation_from_pitch_yaw

    rng = np.random.default_rng(3)
    emb = _room(rng)
    p = np.array([14, 12, 6])
    pitch, yaw = math.radians(-7.0), math.radians(33.0)
    d = pitch_yaw_to_direction(pitch, yaw)
    hyp = _room_goal(emb, p, d, 31)[0]
    cfg = co.CoarseConfig()
    vg = co.verify_grid(emb, cfg.verify_sigma)
    vh = co.verify_points(hyp, 1e-3, 4000)

    def score(R, t):
        return co.verify_pose_scores(vg, vh, R, t, cfg.verify_sigma, cfg.verify_colour_power)

    T0 = np.eye(4)
    T0[:3, :3] = rotation_from_pitch_yaw(pitch + math.radians(4), yaw - math.radians(6))
    T0[:3, 3] = (p + 0.5) * VOXEL + [0.15, -0.15, 0.1]
    T, s = co.refine_poses(score, T0[None])
    assert np.linalg.norm(T[0, :3, 3] - (p + 0.5) * VOXEL) <= 0.1 + 1e-9
    assert math.degrees(math.acos(np.clip(T[0, :3, 2] @ d, -1, 1))) <= 5.0
    assert s[0] > score(T0[None, :3, :3], T0[None, :3, 3])[0] + 0.1


def test_verification_distance_is_the_nearest_occupied_cell_within_sigma():
    """The windowed nearest-cell search equals a Euclidean distance transform truncated at ``verify_sigma``
    (geometry only: colour power 0), within 1e-6, on a random scene with anisotropic cells."""
    from scipy.ndimage import distance_transform_edt

    rng = np.random.default_rng(8)
    emb = _scene(rng, (20, 18, 10), density=0.05)
    emb["z_bin"] = 0.15
    step = np.array([VOXEL, VOXEL, 0.15])
    sigma = 0.45
    vg = co.verify_grid(emb, sigma)
    P = rng.uniform([-1.5, -1.5, 0.5], [1.5, 1.5, 3.5], (300, 3))
    hyp = {"v_points": P, "v_features": np.zeros((len(P), 0), np.float32), "v_weights": np.ones(len(P))}
    T = np.eye(4)
    T[:3, 3] = [2.0, 1.8, 0.2]
    s = co.verify_pose_scores(vg, hyp, T[None, :3, :3], T[None, :3, 3], sigma, 0.0)[0]
    dist = distance_transform_edt(emb["counts"] == 0, sampling=step)
    X = P + T[:3, 3]
    idx = np.floor(X / step).astype(int)
    ok = np.all((idx >= 0) & (idx < emb["counts"].shape), 1)
    d = dist[tuple(idx[ok].T)]
    ref = np.where(d <= sigma + 1e-9, np.exp(-0.5 * (d / sigma) ** 2), 0.0).sum() / len(P)
    assert 0 < ok.mean() < 1 and s == pytest.approx(ref, abs=1e-6)


@pytest.mark.parametrize("field,value", [("verify", -1), ("verify_sigma", 0.0), ("verify_colour_power", -1.0),
                                         ("verify_points", 0)])
def test_verification_options_checked_by_name(field, value):
    from iglnav_geo.errors import ConfigError

    with pytest.raises(ConfigError, match=field):
        co.CoarseConfig(**{field: value}).validate()


def test_verification_is_skipped_for_goals_without_depth_and_keeps_top_k():
    rng = np.random.default_rng(4)
    emb = _room(rng)
    p = np.array([14, 12, 6])
    from iglnav_geo.geometry.icosphere import pitch_yaw_to_direction

    d = pitch_yaw_to_direction(math.radians(-5.0), math.radians(40.0))
    hyp = _room_goal(emb, p, d, 31)
    cfg = co.CoarseConfig(level=1, top_k=3, verify=6, pitch_band_deg=(-90, 90))
    res = co.CoarseLocalizer(cfg, weights=None).search(emb, GoalImage(np.zeros((4, 4, 3), np.uint8), name="v"),
                                                        hypotheses=hyp)
    assert res.info["verified"] == 6 and len(res.candidates) == 3
    assert [c.score for c in res.candidates] == sorted([c.score for c in res.candidates], reverse=True)
    assert np.linalg.norm(res.candidates[0].T_world_cam[:3, 3] - (p + 0.5) * VOXEL) <= 1.0  # the 1 m criterion
    frustum = [dict(hyp[0], kind="frustum", free=np.zeros((0, 3)))]
    res = co.CoarseLocalizer(cfg, weights=None).search(emb, GoalImage(np.zeros((4, 4, 3), np.uint8), name="f"),
                                                        hypotheses=frustum)
    assert res.info["verified"] == 0 and len(res.candidates) == 3


def test_perfect_fit_scores_one_whatever_the_direction():
    """Each kernel is normalised by its own mass: the scene cut from the camera past the kernel cube, looking
    along a grid axis or a diagonal, scores 1 at its own pose, the best of the search (geometry only)."""
    rng = np.random.default_rng(11)
    emb = _scene(rng, (26, 26, 14), density=0.08)
    p = (13, 13, 7)
    emb["counts"][p] = 0
    L = 11
    cfg = co.CoarseConfig(level=1, voxel=VOXEL, kernel_size=L, method="fft", top_k=1, pitch_band_deg=(-90, 90),
                          colour_weight=0.0, free_weight=0.0, verify=0)
    loc = co.CoarseLocalizer(cfg, weights=None)
    axis = int(np.argmax(np.abs(loc.dirs).max(1)))      # the direction nearest a grid axis
    diagonal = int(np.argmin(np.abs(loc.dirs).max(1)))  # the one farthest from every axis
    masses = []
    for n in (axis, diagonal):
        hyps = _cut(emb, p, loc.dirs[n], 3 * L)  # the cut reaches past the kernel cube
        res = co.CoarseLocalizer(cfg, weights=None).search(emb, GoalImage(np.zeros((4, 4, 3), np.uint8),
                                                                           name=f"n{n}"), hypotheses=hyps)
        best = res.candidates[0]
        assert np.allclose([best.x, best.y, best.z], (np.array(p) + 0.5) * VOXEL, atol=1e-9)
        assert best.score == pytest.approx(1.0, abs=1e-4)
        masses.append(co.kernel_voxels(hyps[0], loc.dirs, VOXEL, L)["mass"])
    # the cube clips and rounding merges the goal differently per direction: the case the normaliser is for
    # (a mean normaliser would score the truth mass[n] / mean, here 0.9-1.1)
    assert all(m.min() < 0.9 * m.max() for m in masses)


def test_cascade_climb_scores_neighbours_of_the_best_voxels():
    """climb = N: the 26 neighbours of the best N scored voxels are scored too (climb_rounds times): more
    voxels, the best score no lower, the same exact values where both scored."""
    rng = np.random.default_rng(4)
    emb = _room(rng)
    p = np.array([14, 12, 6])
    from iglnav_geo.geometry.icosphere import pitch_yaw_to_direction

    hyp = _room_goal(emb, p, pitch_yaw_to_direction(math.radians(-5.0), math.radians(40.0)), 31)
    goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="climb")
    out = {}
    for climb in (0, 4):
        cfg = co.CoarseConfig(level=1, kernel_size=21, proposals=6, climb=climb, climb_rounds=2, top_k=1)
        out[climb] = co.CoarseLocalizer(cfg, weights=None).search(emb, goal, hypotheses=hyp)
    assert out[4].info["positions_scored"] > out[0].info["positions_scored"]
    assert out[4].info["positions_scored"] <= out[0].info["positions_scored"] + 2 * 4 * 26
    assert out[4].candidates[0].score >= out[0].candidates[0].score - 1e-6
    for field, value in (("climb", -1), ("climb_rounds", -1)):
        with pytest.raises(co.ConfigError, match=field):
            co.CoarseConfig(**{field: value}).validate()


def test_frustum_kernels_share_one_mass_depth_kernels_keep_their_own():
    """Depth goals: each kernel over its own mass (a perfect fit scores 1). Frustum goals (no depth): one mean
    mass per hypothesis, since the cube clips their far depth samples by direction."""
    rng = np.random.default_rng(5)
    P = rng.uniform([-2, -1, 0.5], [2, 1, 3.5], (3000, 3))
    hyp = {"points": P, "features": rng.dirichlet(np.full(16, 0.3), len(P)).astype(np.float32),
           "weights": np.full(len(P), 0.5), "free": np.zeros((0, 3)), "hfov": 1.2}
    loc = co.CoarseLocalizer(co.CoarseConfig(level=1), weights=None)
    goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="m")
    masses = {}
    for kind in ("depth", "frustum"):
        loc._given_hyps = [dict(hyp, kind=kind)]
        loc._kernel_cache = {}
        masses[kind] = loc.kernels(goal, 16)[1]
    own = masses["depth"]
    assert own.std() > 0.01 * own.mean()  # the cube clips the goal differently by direction
    assert np.allclose(masses["frustum"], own.mean())
