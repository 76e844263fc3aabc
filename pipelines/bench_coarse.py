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
    repeats near-equal places).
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


def run(quick: bool = False, level: int = 3, ref_directions: int = 2, steps: int = 6, threads: int = 2,
        full_search: bool = False) -> dict:
    import torch

    from iglnav_geo.localize import coarse as co
    from iglnav_geo.localize.types import GoalImage

    torch.set_num_threads(threads)
    reps = 3 if quick else 6
    emb = floor_plan()
    rng = np.random.default_rng(1)
    T_true, hyp = _free_pose(emb, rng, level)
    goal = GoalImage(np.zeros((4, 4, 3), np.uint8), name="bench")
    cfg = co.CoarseConfig(level=level)
    loc = co.CoarseLocalizer(cfg, weights=None)
    t0 = time.perf_counter()
    r = loc.search(emb, goal, hypotheses=[hyp])
    first = time.perf_counter() - t0
    rep, rep_cpu, rep_ver = [], [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        r = loc.search(emb, goal, hypotheses=[hyp])
        rep.append(time.perf_counter() - t0)
        rep_cpu.append(time.process_time() - c0)
        rep_ver.append(r.seconds - r.info["search_seconds_before_verify"])
    one = []  # the same search on one torch thread, same run: on a loaded shared box 2 threads cost twice the CPU
    if threads != 1:
        torch.set_num_threads(1)
        for _ in range(reps):
            t0 = time.perf_counter()
            loc.search(emb, goal, hypotheses=[hyp])
            one.append(time.perf_counter() - t0)
        torch.set_num_threads(threads)
    top = r.candidates[0]
    # the exact score at the goal's own voxel and direction: above the cascade's best means the proposal stage,
    # not the score, lost the goal (the floor plan repeats boxes and doorways: near-equal places abound)
    grid, S = loc._scene(emb, cfg.voxel)
    K, mass = loc.kernels(goal, grid["feature_dim"])[:2]
    vox = np.floor((T_true[:3, 3] - grid["origin"]) / cfg.voxel).astype(np.int64)
    n_true = int(np.argmax(loc.dirs @ T_true[:3, 2]))
    with torch.no_grad():
        truth_score = float(co.score_at(S, K[n_true:n_true + 1], vox[None])[0, 0]) / float(mass[n_true])
    vh = co.verify_points(hyp, float(emb["cell_size"]), cfg.verify_points)
    truth_verify = float(co.verify_pose_scores(co.verify_grid(emb, cfg.verify_sigma), vh, T_true[None, :3, :3],
                                               T_true[None, :3, 3], cfg.verify_sigma, cfg.verify_colour_power)[0])
    # the faster option: the proposal pass over level-1 directions (the exact level-g kernels are shared)
    fast = co.CoarseLocalizer(co.CoarseConfig(level=level, proposal_level=1), weights=None)
    fast._kernel_cache = {k: v for k, v in loc._kernel_cache.items() if k in ("hyps", "main", "sparse")}
    fast._scene_cache = {k: v for k, v in loc._scene_cache.items() if k == "verify"}
    fast._heads = loc._heads
    fast.search(emb, goal, hypotheses=[hyp])
    rep1, rep1_cpu = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        r1 = fast.search(emb, goal, hypotheses=[hyp])
        rep1.append(time.perf_counter() - t0)
        rep1_cpu.append(time.process_time() - c0)
    p1_err = float(np.linalg.norm(r1.candidates[0].T_world_cam[:3, 3] - T_true[:3, 3]))
    pos_err = float(np.linalg.norm(top.T_world_cam[:3, 3] - T_true[:3, 3]))
    dir_err = math.degrees(math.acos(float(np.clip(top.T_world_cam[:3, 2] @ T_true[:3, 2], -1, 1))))

    full = co.CoarseLocalizer(co.CoarseConfig(level=level, method="fft"), weights=None)
    full._given_hyps = [hyp]
    pick = np.linspace(0, len(loc.dirs) - 1, ref_directions).astype(int)
    if full_search:  # the exact FFT over every direction (minutes on a loaded machine)
        t0 = time.perf_counter()
        full.activation(emb, goal, method="fft")
        t_fft = time.perf_counter() - t0
        rf = full.search(emb, goal, hypotheses=[hyp])
        agree_top1 = bool(np.allclose(rf.candidates[0].T_world_cam, top.T_world_cam))
        fft_err = float(np.linalg.norm(rf.candidates[0].T_world_cam[:3, 3] - T_true[:3, 3]))
    else:  # one FFT batch of directions, timed and scaled to all (the transforms are built, not cached)
        sub = loc.dirs[np.arange(min(cfg.chunk, len(loc.dirs)))]
        t0 = time.perf_counter()
        full.activation(emb, goal, method="fft", dirs=sub, tag="chunk")
        t_fft = (time.perf_counter() - t0) * len(loc.dirs) / len(sub)
        agree_top1, fft_err = None, None

    # reference: conv3d over the same scene tensor with a few of the same kernels, scaled to all directions;
    # the FFT activation of the same kernels must agree with it
    act = full.activation(emb, goal, method="fft", dirs=loc.dirs[pick], tag="ref")
    grid = act["grid"]
    with torch.no_grad():
        S = act["S"]
        K, mass = full.kernels(goal, grid["feature_dim"], dirs=loc.dirs[pick], tag="ref")[:2]
        t0 = time.perf_counter()
        ref = co.correlate_direct(S, K)
        t_ref_part = time.perf_counter() - t0
        diff = float((act["A"] - ref / torch.from_numpy(mass.astype(np.float32))[:, None, None, None]).abs().max())
        scale = float(act["A"].abs().max())
    t_ref = t_ref_part * len(loc.dirs) / len(pick)

    # growing map: the scene revealed in x slices, one cascade search per step, the goal's kernels reused
    grow = co.CoarseLocalizer(cfg, weights=None)
    per_step = []
    n = emb["counts"].shape[0]
    for k in range(1, steps + 1):
        cut = int(n * (0.5 + 0.5 * k / steps))
        e = dict(emb, features=emb["features"][:cut], counts=emb["counts"][:cut])
        t0 = time.perf_counter()
        grow.search(e, goal, hypotheses=[hyp])
        per_step.append(time.perf_counter() - t0)

    med = float(np.median(rep))
    return {
        "scene_m": [20.0, 20.0, 2.6], "level": level, "directions": int(len(loc.dirs)),
        "search_voxel_m": cfg.voxel, "kernel_size": cfg.kernel_size, "grid_shape": r.info["grid_shape"],
        "threads": threads, "cascade_first_search_seconds": first, "cascade_search_seconds_median": med,
        "cascade_search_cpu_seconds_median": float(np.median(rep_cpu)),
        "verify_candidates": int(cfg.verify), "verify_and_nms_seconds_median": float(np.median(rep_ver)),
        "cascade_positions_scored": r.info["positions_scored"],
        "cascade_proposal_level1_search_seconds_median": float(np.median(rep1)),
        "cascade_proposal_level1_search_cpu_seconds_median": float(np.median(rep1_cpu)),
        "cascade_proposal_level1_top1_position_error_m": p1_err, "fft_full_search_seconds": t_fft,
        "direct_conv3d_seconds_estimated": t_ref, "direct_conv3d_directions_timed": int(len(pick)),
        "speedup_cascade_vs_direct": t_ref / med, "speedup_fft_vs_direct": t_ref / t_fft,
        "fft_full_search_timed": "all directions" if full_search
        else f"{min(cfg.chunk, len(loc.dirs))} directions, scaled",
        "fft_vs_direct_max_abs_diff": diff, "activation_max_abs": scale, "fft_matches_direct_1e-4": diff <= 1e-4,
        "cascade_top1_equals_full_search": agree_top1, "top1_position_error_m": pos_err,
        "top1_score": float(top.score), "truth_exact_score": truth_score, "truth_verify_score": truth_verify,
        "fft_top1_position_error_m": fft_err,
        "top1_direction_error_deg": dir_err, "growing_map_step_seconds": per_step,
        "growing_map_step_seconds_median": float(np.median(per_step)), "target_seconds": 0.5,
        "cascade_search_seconds_median_1_thread": float(np.median(one)) if one else med,
        "meets_target": min(med, float(np.median(one)) if one else med) <= 0.5,
    }
