"""``iglnav bench coarse``: the coarse 5-DoF search at icosphere level 3 in a 20 m x 20 m scene, against direct
``torch.nn.functional.conv3d`` on the same inputs in the same run.

Scene: a procedural 20 m x 20 m x 2.6 m floor plan as a pillar embedding (0.1 m cells, 16 soft-histogram
channels): floor, outer walls, interior walls with doorways, boxes, every surface with its own colour and a
random texture. Goal: the first surface along each ray of a 60 x 45-ray camera (HFOV ~62 deg, 3 m range) from a
free pose, with the free space in front of it, in the camera frame (what a goal with depth gives).
Measured (``quick`` halves the repetitions):
  - ``cascade`` (the default path, the verification of its best ``verify`` candidates included): first search
    (kernels built and transformed) and repeated searches (the goal's kernels and transforms cached; the
    verification's part reported apart): median wall seconds and CPU seconds (all threads; on a shared
    machine the wall time inflates with the load, the CPU time much less);
  - ``fft``: the exact correlation over every voxel and direction: one batch of ``chunk`` directions timed and
    scaled to all (``full_search=True``: the whole search, and the cascade's top-1 compared with it);
  - reference: ``conv3d`` of the same scene tensor with ``ref_directions`` of the same kernels, timed and scaled
    to all directions (the whole level-3 conv3d takes minutes); the FFT activation of those directions must agree
    with it (max abs difference);
  - per-step cost on a growing map: the scene revealed in ``steps`` growing slices, one cascade search each;
  - the goal: the cascade's top-1 error and score (the verification's when ``verify`` > 0), the exact voxel
    score at the goal's own voxel and direction and the verification score at its own pose (the floor plan
    repeats near-equal places);
  - without depth (``view``): the floor plan's cells as coloured Gaussians (:func:`plan_gaussians`), the goal
    photo rendered at the goal's pose, found by the view search (:mod:`iglnav_geo.localize.coarse_verify`):
    first search (the lattice's panoramas built), repeated searches (cached), top-1 error, and its time over the
    depth cascade's in the same run;
  - the goal set (``goals``, half with ``quick``): the same free goal poses searched with depth (the cascade) and
    without (the view search on the photo rendered there), in the same run: top-1 and top-5 within 1 m, median
    top-1 error and median search seconds of each, the no-depth lattice build apart.
"""
from __future__ import annotations

import math
import time

import numpy as np


def floor_plan(extent: float = 20.0, height: float = 2.6, cell: float = 0.1, C: int = 16, seed: int = 0) -> dict:
    """A procedural floor plan as a map embedding dict (features, counts, origin, cell_size, z_bin, T_align)."""
    rng = np.random.default_rng(seed)
    n, nz = int(round(extent / cell)), int(round(height / cell))
    counts = np.zeros((n, n, nz), np.int32)
    feats = np.zeros((n, n, nz, C), np.float32)

    def put(sl):
        counts[sl] = 4
        feats[sl] = rng.dirichlet(np.full(C, 0.3))

    put(np.s_[:, :, 0])
    for sl in (np.s_[0, :, :], np.s_[-1, :, :], np.s_[:, 0, :], np.s_[:, -1, :]):
        put(sl)
    room = int(round(5.0 / cell))
    door = int(round(1.0 / cell))
    for k in range(room, n - 1, room):  # interior walls every 5 m with a doorway per room
        for a in range(0, n, room):
            d0 = a + rng.integers(door, room - 2 * door)
            put(np.s_[k, a:d0, :])
            put(np.s_[k, d0 + door:a + room, :])
            d1 = a + rng.integers(door, room - 2 * door)
            put(np.s_[a:d1, k, :])
            put(np.s_[d1 + door:a + room, k, :])
    for _ in range(int(extent * extent / 4)):  # furniture
        x, y = rng.integers(2, n - 12, 2)
        w, d = rng.integers(4, 12, 2)
        put(np.s_[x:x + w, y:y + d, 1:int(rng.integers(4, 12))])
    tex = (rng.random(counts.shape) < 0.5) & (counts > 0)
    feats[tex] = rng.dirichlet(np.full(C, 0.3), size=int(tex.sum()))
    return {"features": feats, "counts": counts, "origin": np.zeros(3), "cell_size": cell, "z_bin": cell,
            "T_align": np.eye(4)}


def view_points(emb: dict, T_world_cam: np.ndarray, max_range: float = 3.0, nu: int = 60, nv: int = 45,
                hfov: float = math.radians(62.0), cfg=None) -> dict:
    """Goal hypothesis of a camera at ``T_world_cam`` in the embedding: first occupied cell along each ray, and
    the free space in front of those points as a goal photo's would be (:func:`coarse.free_space`, ``cfg``)."""
    from iglnav_geo.localize.coarse import CoarseConfig, free_space

    cell = emb["cell_size"]
    t = np.arange(0.05, max_range, 0.05)
    tan = math.tan(hfov / 2)
    u, v = np.meshgrid(np.linspace(-tan, tan, nu), np.linspace(-tan * nv / nu, tan * nv / nu, nv))
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    pts = T_world_cam[:3, 3] + (rays[:, None, :] * t[None, :, None]) @ T_world_cam[:3, :3].T  # (R, T, 3)
    idx = np.floor((pts - emb["origin"]) / cell).astype(int)
    shape = np.array(emb["counts"].shape)
    inside = np.all((idx >= 0) & (idx < shape), -1)
    occ = np.zeros(inside.shape, bool)
    occ[inside] = emb["counts"][tuple(idx[inside].T)] > 0
    first = np.where(occ.any(1), occ.argmax(1), -1)
    hit = first >= 0
    P = rays[hit] * t[first[hit], None]
    F = emb["features"][tuple(idx[hit, first[hit]].T)]
    return {"points": P, "features": F, "weights": np.ones(len(P)), "free": free_space(P, cfg or CoarseConfig()),
            "hfov": hfov, "kind": "depth"}


def _free_pose(emb: dict, rng: np.random.Generator, level: int) -> np.ndarray:
    from scipy.ndimage import binary_dilation

    from iglnav_geo.geometry.icosphere import rotation_from_direction
    from iglnav_geo.localize.coarse import search_directions

    clear = ~binary_dilation(emb["counts"] > 0, iterations=4)
    cand = np.argwhere(clear[:, :, 8:18])
    dirs = search_directions(level)
    while True:
        c = cand[rng.integers(len(cand))] + [0, 0, 8]
        T = np.eye(4)
        T[:3, :3] = rotation_from_direction(dirs[rng.integers(len(dirs))])
        T[:3, 3] = (c + 0.5) * emb["cell_size"]
        hyp = view_points(emb, T)
        if len(hyp["points"]) > 2000:
            return T, hyp


def _timed(fn, reps: int) -> tuple:
    """``(last result, wall seconds, CPU seconds)`` of ``reps`` calls of ``fn()``."""
    wall, cpu, r = [], [], None
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        r = fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return r, wall, cpu


def _cascade_rows(loc, emb, goal, hyp, reps: int, threads: int) -> dict:
    """The default search: first call, repeated calls (verification apart), and the same on one torch thread (on a
    loaded shared box 2 threads cost twice the CPU)."""
    import torch

    t0 = time.perf_counter()
    loc.search(emb, goal, hypotheses=[hyp])
    first = time.perf_counter() - t0
    ver = []

    def once():
        r = loc.search(emb, goal, hypotheses=[hyp])
        ver.append(r.seconds - r.info["search_seconds_before_verify"])
        return r
    r, rep, rep_cpu = _timed(once, reps)
    one = []
    if threads != 1:
        torch.set_num_threads(1)
        one = _timed(lambda: loc.search(emb, goal, hypotheses=[hyp]), reps)[1]
        torch.set_num_threads(threads)
    return {"result": r, "first": first, "median": float(np.median(rep)), "cpu": float(np.median(rep_cpu)),
            "verify": float(np.median(ver)), "one": float(np.median(one)) if one else float(np.median(rep))}


def _truth_scores(co, loc, emb, goal, hyp, T_true, cfg) -> tuple:
    """The exact voxel score at the goal's own voxel and direction (above the cascade's best means the proposal
    stage, not the score, lost the goal: the floor plan repeats boxes and doorways) and the verification score
    at its own pose."""
    import torch

    grid, S = loc._scene(emb, cfg.voxel)
    K, mass = loc.kernels(goal, grid["feature_dim"])[:2]
    vox = np.floor((T_true[:3, 3] - grid["origin"]) / cfg.voxel).astype(np.int64)
    n_true = int(np.argmax(loc.dirs @ T_true[:3, 2]))
    with torch.no_grad():
        truth_score = float(co.score_at(S, K[n_true:n_true + 1], vox[None])[0, 0]) / float(mass[n_true])
    vh = co.verify_points(hyp, float(emb["cell_size"]), cfg.verify_points)
    truth_verify = float(co.verify_pose_scores(co.verify_grid(emb, cfg.verify_sigma), vh, T_true[None, :3, :3],
                                               T_true[None, :3, 3], cfg.verify_sigma, cfg.verify_colour_power)[0])
    return truth_score, truth_verify


def _proposal_level1(co, loc, emb, goal, hyp, T_true, level: int, reps: int) -> dict:
    """The faster option: the proposal pass over level-1 directions (the exact level-g kernels are shared)."""
    fast = co.CoarseLocalizer(co.CoarseConfig(level=level, proposal_level=1), weights=None)
    fast._kernel_cache = {k: v for k, v in loc._kernel_cache.items() if k in ("hyps", "main", "sparse")}
    fast._scene_cache = {k: v for k, v in loc._scene_cache.items() if k == "verify"}
    fast._heads = loc._heads
    fast.search(emb, goal, hypotheses=[hyp])
    r1, wall, cpu = _timed(lambda: fast.search(emb, goal, hypotheses=[hyp]), reps)
    return {"cascade_proposal_level1_search_seconds_median": float(np.median(wall)),
            "cascade_proposal_level1_search_cpu_seconds_median": float(np.median(cpu)),
            "cascade_proposal_level1_top1_position_error_m": float(np.linalg.norm(
                r1.candidates[0].T_world_cam[:3, 3] - T_true[:3, 3]))}


def _fft_and_direct(co, loc, emb, goal, hyp, T_true, top, level: int, ref_directions: int, full_search: bool,
                    chunk: int) -> dict:
    """The exact FFT search (all directions with ``full_search``, else one batch scaled) and the conv3d
    reference on a few of the same kernels, scaled to all directions; the FFT activation of those directions
    must agree with it."""
    import torch

    full = co.CoarseLocalizer(co.CoarseConfig(level=level, method="fft"), weights=None)
    full._given_hyps = [hyp]
    pick = np.linspace(0, len(loc.dirs) - 1, ref_directions).astype(int)
    agree_top1, fft_err = None, None
    if full_search:  # the exact FFT over every direction (minutes on a loaded machine)
        t0 = time.perf_counter()
        full.activation(emb, goal, method="fft")
        t_fft = time.perf_counter() - t0
        rf = full.search(emb, goal, hypotheses=[hyp])
        agree_top1 = bool(np.allclose(rf.candidates[0].T_world_cam, top.T_world_cam))
        fft_err = float(np.linalg.norm(rf.candidates[0].T_world_cam[:3, 3] - T_true[:3, 3]))
    else:  # one FFT batch of directions, timed and scaled to all (the transforms are built, not cached)
        sub = loc.dirs[np.arange(min(chunk, len(loc.dirs)))]
        t0 = time.perf_counter()
        full.activation(emb, goal, method="fft", dirs=sub, tag="chunk")
        t_fft = (time.perf_counter() - t0) * len(loc.dirs) / len(sub)
    act = full.activation(emb, goal, method="fft", dirs=loc.dirs[pick], tag="ref")
    with torch.no_grad():
        K, mass = full.kernels(goal, act["grid"]["feature_dim"], dirs=loc.dirs[pick], tag="ref")[:2]
        t0 = time.perf_counter()
        ref = co.correlate_direct(act["S"], K)
        t_ref = (time.perf_counter() - t0) * len(loc.dirs) / len(pick)
        diff = float((act["A"] - ref / torch.from_numpy(mass.astype(np.float32))[:, None, None, None]).abs().max())
        scale = float(act["A"].abs().max())
    return {"fft_full_search_seconds": t_fft, "direct_conv3d_seconds_estimated": t_ref,
            "direct_conv3d_directions_timed": int(len(pick)), "speedup_fft_vs_direct": t_ref / t_fft,
            "fft_full_search_timed": "all directions" if full_search
            else f"{min(chunk, len(loc.dirs))} directions, scaled",
            "fft_vs_direct_max_abs_diff": diff, "activation_max_abs": scale, "fft_matches_direct_1e-4": diff <= 1e-4,
            "cascade_top1_equals_full_search": agree_top1, "fft_top1_position_error_m": fft_err}


def _growing(co, cfg, emb, goal, hyp, steps: int) -> list:
    """Per-step cost on a growing map: the scene revealed in x slices, one cascade search per step, the goal's
    kernels reused."""
    grow = co.CoarseLocalizer(cfg, weights=None)
    per_step = []
    n = emb["counts"].shape[0]
    for k in range(1, steps + 1):
        cut = int(n * (0.5 + 0.5 * k / steps))
        e = dict(emb, features=emb["features"][:cut], counts=emb["counts"][:cut])
        t0 = time.perf_counter()
        grow.search(e, goal, hypotheses=[hyp])
        per_step.append(time.perf_counter() - t0)
    return per_step


def plan_gaussians(emb: dict, seed: int = 0):
    """The floor plan's occupied cells as Gaussians (one per cell, 0.06 m, opaque), each cell's colour a fixed
    random projection of its 16-channel features to RGB (so every surface keeps its own colour and texture)."""
    from iglnav_geo.gaussians.types import Gaussians, rgb_to_sh0

    idx = np.argwhere(emb["counts"] > 0)
    F = emb["features"][tuple(idx.T)]
    W = np.random.default_rng(seed).uniform(0.0, 1.0, (F.shape[1], 3))
    rgb = F @ W
    rgb = 0.05 + 0.9 * (rgb - rgb.min(0)) / np.maximum(rgb.max(0) - rgb.min(0), 1e-9)
    n = len(idx)
    return Gaussians(means=(emb["origin"] + (idx + 0.5) * emb["cell_size"]).astype(np.float32),
                     quats=np.tile(np.float32([1, 0, 0, 0]), (n, 1)), scales=np.full((n, 3), 0.06, np.float32),
                     opacities=np.full(n, 0.95, np.float32), sh=rgb_to_sh0(rgb).astype(np.float32)[:, None, :])


def _view_rows(co, emb, T_true, level: int, reps: int) -> dict:
    """The search of a goal WITHOUT depth: the photo rendered at the goal's pose from the floor plan's Gaussians,
    found by the view search (:mod:`iglnav_geo.localize.coarse_verify`): first search (lattice panoramas built)
    and repeated searches (cached), top-1 error."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.localize.views import as_render_gaussians, render_view

    g = plan_gaussians(emb)
    cam = Camera.from_hfov(160, 120, math.radians(62.0))
    rgb = render_view(as_render_gaussians(g), cam, T_true)[0]
    goal = GoalImage(rgb, None, cam, name="bench-view")
    loc = co.CoarseLocalizer(co.CoarseConfig(level=level), weights=None)
    t0, c0 = time.perf_counter(), time.process_time()
    loc.search(emb, goal, gaussians=g)
    first, first_cpu = time.perf_counter() - t0, time.process_time() - c0
    r, wall, cpu = _timed(lambda: loc.search(emb, goal, gaussians=g), reps)
    top = r.candidates[0].T_world_cam
    return {"view_no_depth_first_search_seconds": first, "view_no_depth_first_search_cpu_seconds": first_cpu,
            "view_no_depth_search_seconds_median": float(np.median(wall)),
            "view_no_depth_search_cpu_seconds_median": float(np.median(cpu)),
            "view_no_depth_lattice_positions": r.info["lattice_positions"],
            "view_no_depth_top1_position_error_m": float(np.linalg.norm(top[:3, 3] - T_true[:3, 3])),
            "view_no_depth_top1_direction_error_deg": math.degrees(math.acos(float(np.clip(
                top[:3, 2] @ T_true[:3, 2], -1, 1)))), "view_no_depth_top1_score": float(r.candidates[0].score)}


def _pose_errors(cands, T_true: np.ndarray) -> tuple:
    """``(top-1 position error m, top-1 direction error deg, best position error of the top 5 m)``."""
    if not cands:
        return math.inf, 180.0, math.inf
    e = [float(np.linalg.norm(c.T_world_cam[:3, 3] - T_true[:3, 3])) for c in cands[:5]]
    d = math.degrees(math.acos(float(np.clip(cands[0].T_world_cam[:3, 2] @ T_true[:3, 2], -1, 1))))
    return e[0], d, min(e)


def _goal_set_rows(co, emb, level: int, n_goals: int, seed: int = 2) -> dict:
    """The same ``n_goals`` free goal poses searched with depth (the cascade on the goal's points) and without
    (the photo rendered from the floor plan's Gaussians, the view search), in the same run: per variant top-1
    and top-5 within 1 m, the median top-1 error, the median search seconds (wall and CPU) and, without depth,
    the lattice build (the first search over the repeated one's median)."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.localize.views import as_render_gaussians, render_view

    g = plan_gaussians(emb)
    rg = as_render_gaussians(g)
    cam = Camera.from_hfov(160, 120, math.radians(62.0))
    loc = co.CoarseLocalizer(co.CoarseConfig(level=level), weights=None)
    rng = np.random.default_rng(seed)
    rows = {"depth": [], "no_depth": []}
    t0 = time.perf_counter()
    loc.viewer.prepare(emb, g)  # the lattice's panoramas (once per map)
    build = time.perf_counter() - t0
    for _ in range(n_goals):
        T, hyp = _free_pose(emb, rng, level)
        depth_goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="bench")
        photo = GoalImage(render_view(rg, cam, T)[0], None, cam, name="bench-view")
        for kind, fn in (("depth", lambda: loc.search(emb, depth_goal, hypotheses=[hyp])),
                         ("no_depth", lambda: loc.search(emb, photo, gaussians=g))):
            r, wall, cpu = _timed(fn, 1)
            rows[kind].append((*_pose_errors(r.candidates, T), wall[0], cpu[0]))
    out = {"goal_set_goals": n_goals, "goal_set_no_depth_lattice_build_seconds": build}
    for kind, v in rows.items():
        a = np.array(v)
        out.update({f"goal_set_{kind}_top1_within_1m": float(np.mean(a[:, 0] <= 1.0)),
                    f"goal_set_{kind}_top1_within_1m_30deg": float(np.mean((a[:, 0] <= 1.0) & (a[:, 1] <= 30.0))),
                    f"goal_set_{kind}_top5_within_1m": float(np.mean(a[:, 2] <= 1.0)),
                    f"goal_set_{kind}_median_error_m": float(np.median(a[:, 0])),
                    f"goal_set_{kind}_search_seconds_median": float(np.median(a[:, 3])),
                    f"goal_set_{kind}_search_cpu_seconds_median": float(np.median(a[:, 4]))})
    return out


def run(quick: bool = False, level: int = 3, ref_directions: int = 2, steps: int = 6, threads: int = 2,
        full_search: bool = False, view: bool = True, goals: int = 12) -> dict:
    import torch

    from iglnav_geo.localize import coarse as co
    from iglnav_geo.localize.types import GoalImage

    torch.set_num_threads(threads)
    reps = 3 if quick else 6
    emb = floor_plan()
    T_true, hyp = _free_pose(emb, np.random.default_rng(1), level)
    goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="bench")
    cfg = co.CoarseConfig(level=level)
    loc = co.CoarseLocalizer(cfg, weights=None)
    cas = _cascade_rows(loc, emb, goal, hyp, reps, threads)
    r = cas["result"]
    top = r.candidates[0]
    truth_score, truth_verify = _truth_scores(co, loc, emb, goal, hyp, T_true, cfg)
    p1 = _proposal_level1(co, loc, emb, goal, hyp, T_true, level, reps)
    ref = _fft_and_direct(co, loc, emb, goal, hyp, T_true, top, level, ref_directions, full_search, cfg.chunk)
    per_step = _growing(co, cfg, emb, goal, hyp, steps)
    vw = _view_rows(co, emb, T_true, level, reps) if view else {}
    if view and goals:
        vw.update(_goal_set_rows(co, emb, level, goals // 2 if quick else goals))
    med = cas["median"]
    out = {
        "scene_m": [20.0, 20.0, 2.6], "level": level, "directions": int(len(loc.dirs)),
        "search_voxel_m": cfg.voxel, "kernel_size": cfg.kernel_size, "grid_shape": r.info["grid_shape"],
        "threads": threads, "cascade_first_search_seconds": cas["first"], "cascade_search_seconds_median": med,
        "cascade_search_cpu_seconds_median": cas["cpu"],
        "verify_candidates": int(cfg.verify), "verify_and_nms_seconds_median": cas["verify"],
        "cascade_positions_scored": r.info["positions_scored"], **p1, **ref,
        "speedup_cascade_vs_direct": ref["direct_conv3d_seconds_estimated"] / med,
        "top1_position_error_m": float(np.linalg.norm(top.T_world_cam[:3, 3] - T_true[:3, 3])),
        "top1_score": float(top.score), "truth_exact_score": truth_score, "truth_verify_score": truth_verify,
        "top1_direction_error_deg": math.degrees(math.acos(float(np.clip(top.T_world_cam[:3, 2] @ T_true[:3, 2],
                                                                         -1, 1)))),
        "growing_map_step_seconds": per_step, "growing_map_step_seconds_median": float(np.median(per_step)),
        "target_seconds": 0.5, "cascade_search_seconds_median_1_thread": cas["one"],
        "meets_target": min(med, cas["one"]) <= 0.5, **vw,
    }
    if vw:
        out["view_no_depth_vs_depth_cascade_seconds_ratio"] = vw["view_no_depth_search_seconds_median"] / med
    return out
