"""Runner: train the coarse search's projections f1, f2 (and the free-space weight) on simulator data.

Steps: for each builtin apartment seed, explore it (random navigable points, a look-around of agent views each)
and build the Gaussian map with the same predictor the search uses -> sample free-view goal cameras (HFOV
40-100 deg, height 0.5-2 m, pitch -40..40 deg, 160x120) whose view is at least ``min_mapped`` mapped, render
their photo and depth -> lift them (the search's own goal path) -> per optimisation step one goal: its kernels
through f2 over the level-``level`` directions, the scene through f1, the exact activation at the true camera
voxel's neighbourhood and at ``negatives`` random free voxels (differentiable gather, the same sum as the
correlation) -> loss = focal loss on the activation (positives: voxels within ``pos_radius`` of the true camera
and directions within ``pos_angle_deg`` of its viewing direction) + cross-entropy of the softmax over all scored
(voxel, direction) pairs towards the positives -> Adam. The predictor's feature head is not trained here (the
map's features stay the shipped predictor's), so saved heads work on any map built with that predictor.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from iglnav_geo.config import ConfigBase


@dataclass
class TrainCoarseConfig(ConfigBase):
    scenes: tuple = (101, 102)       # builtin apartment seeds trained on
    goals_per_scene: int = 30        # goal photos sampled per scene
    explore_points: int = 14         # navigable positions of the map's exploration, per scene
    explore_yaws: int = 6            # views at each of those positions
    level: int = 1                   # icosphere level of the training directions (the heads act per voxel, so
    #                                  they need not be the search's)
    voxel: float = 0.2               # search voxel, metres
    kernel_size: int = 27            # L, kernel edge, voxels
    negatives: int = 64              # random free voxels scored per step as negatives
    pos_radius: float = 0.3          # voxels within this of the true camera are positives, metres
    pos_angle_deg: float = 20.0      # ... in directions within this of the true one, degrees
    focal_gamma: float = 2.0         # focal loss exponent
    focal_alpha: float = 0.25        # focal loss weight of the positives
    temperature: float = 0.05        # softmax temperature of the cross-entropy term
    ce_weight: float = 1.0           # weight of the cross-entropy term against the focal term
    steps: int = 300                 # optimisation steps, at most
    minutes: float = 12.0            # stop after this many minutes
    lr: float = 3e-3                 # Adam learning rate
    seed: int = 0                    # random seed
    min_mapped: float = 0.5          # a goal's view must be at least this fraction mapped
    threads: int = 2                 # torch CPU threads
    out_dim: int = 4                 # C', output channels of the heads f1, f2
    hidden: int = 32                 # hidden channels of the heads


def _explore(sim, rng, points: int, yaws: int):
    from iglnav_geo.sim.motion import camera_pose

    frames = []
    for _ in range(points):
        xy = sim.grid.sample_navigable(rng, min_clearance=0.3)
        for k in range(yaws):
            T = camera_pose(np.array([xy[0], xy[1], sim.grid.floor_z]), 2 * math.pi * k / yaws + rng.uniform(0, 1),
                            sim.protocol.camera_height_m)
            frames.append(sim.sensor.frame(T, index=len(frames), timestamp=float(len(frames))))
    return frames


def _goal_samples(scene, sim, emb, rng, n: int, min_mapped: float, max_tries: int = 400):
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.pipelines.eval_localization import mapped_fraction
    from iglnav_geo.sim.episodes import goal_photo_ok
    from iglnav_geo.sim.motion import camera_pose
    from iglnav_geo.sim.sensor import render_rgbd

    out = []
    for _ in range(max_tries):
        if len(out) >= n:
            break
        xy = sim.grid.sample_navigable(rng, min_clearance=0.2)
        cam = Camera.from_hfov(160, 120, math.radians(rng.uniform(40, 100)))
        T = camera_pose(np.array([xy[0], xy[1], sim.grid.floor_z]), rng.uniform(-math.pi, math.pi),
                        rng.uniform(0.5, 2.0), math.radians(rng.uniform(-40, 40)))
        rgb, depth = render_rgbd(scene, cam, T, 10.0)
        if not goal_photo_ok(depth)[0]:
            continue
        g = GoalImage(rgb, depth, cam, name=f"train-{len(out)}")
        if mapped_fraction(emb, g, T) < min_mapped:
            continue
        out.append((g, T))
    return out


def activation_at(S, kv: dict, heads, positions, C_out: int):
    """Differentiable activation ``(N, M)`` at camera voxels ``positions (M, 3)``: the correlation's sum over the
    kernels' occupied voxels (f2 features) and free voxels (``-free_weight`` times the scene occupancy)."""
    import torch
    import torch.nn.functional as Fn

    N, L = kv["N"], kv["L"]
    h = L // 2
    C, X, Y, Z = S.shape
    Sp = Fn.pad(S, (h, h, h, h, h, h)).reshape(C, -1)
    Yp, Zp = Y + 2 * h, Z + 2 * h
    pos = torch.as_tensor(np.asarray(positions, np.int64))
    base = (pos[:, 0] * Yp + pos[:, 1]) * Zp + pos[:, 2]

    def offsets(rows):
        o = rows % L ** 3
        return torch.as_tensor((o // (L * L) * Yp + (o // L) % L) * Zp + o % L), torch.as_tensor(rows // L ** 3)

    off, n_of = offsets(kv["rows"])
    x = torch.from_numpy(np.concatenate([np.ones((len(kv["rows"]), 1), np.float32), kv["features"]], 1))
    y = heads.f2(x) * torch.from_numpy(kv["strength"])[:, None]  # (R, C')
    G = Sp[:C_out][:, off[:, None] + base[None]]  # (C', R, M)
    contrib = torch.einsum("rc,crm->rm", y, G)
    A = torch.zeros(N, len(pos), dtype=contrib.dtype).index_add(0, n_of, contrib)
    if len(kv["free"]):
        foff, fn = offsets(kv["free"])
        occ = Sp[C_out][foff[:, None] + base[None]]  # (F, M)
        A = A - heads.free_weight * torch.zeros(N, len(pos)).index_add(0, fn, occ)
    return A


def run(out: str, config: Optional[TrainCoarseConfig] = None, progress: Optional[Callable] = None) -> dict:
    """Train the heads (module docstring) and save them to ``out``; returns the saved meta and ``out``."""
    import torch

    from iglnav_geo.localize.coarse import CoarseConfig, search_directions
    from iglnav_geo.networks.coarse_heads import CoarseHeads

    cfg = config or TrainCoarseConfig()
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    t_start = time.perf_counter()
    ccfg = CoarseConfig(level=cfg.level, voxel=cfg.voxel, kernel_size=cfg.kernel_size, out_dim=cfg.out_dim)
    dirs = search_directions(cfg.level, ccfg.pitch_band_deg)
    data = _training_data(cfg, ccfg, dirs, rng)
    n_goals = sum(len(it) for _, it in data)
    t_data = time.perf_counter() - t_start
    heads = CoarseHeads(data[0][0]["feature_dim"], cfg.out_dim, hidden=cfg.hidden)
    losses, top1 = _train(heads, data, dirs, cfg, rng, t_start, progress)
    heads.trained = True
    k = max(1, len(losses) // 5)
    meta = {"config": cfg.to_dict(), "steps": len(losses), "goals": n_goals, "data_seconds": t_data,
            "seconds": time.perf_counter() - t_start, "loss_first": float(np.mean(losses[:k])) if losses else None,
            "loss_last": float(np.mean(losses[-k:])) if losses else None,
            "train_top1_first": float(np.mean(top1[:k])) if top1 else None,
            "train_top1_last": float(np.mean(top1[-k:])) if top1 else None,
            "free_weight": float(heads.free_weight.detach())}
    heads.save(out, meta)
    return {"out": str(out), **meta}


def _training_data(cfg: TrainCoarseConfig, ccfg, dirs: np.ndarray, rng) -> list:
    """Per scene of ``cfg.scenes``: its search grid and its goals ``[(kernel voxels, true camera position, true
    viewing direction)]``, both in the map's aligned frame (one predictor shared by every scene's map)."""
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
    from iglnav_geo.localize.coarse import goal_hypotheses, kernel_voxels, scene_grid
    from iglnav_geo.sim.motion import Simulator
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene

    data = []  # (grid, [(kv, true voxel, true direction)])
    predictor = None
    for seed in cfg.scenes:
        scene = load_scene(f"builtin:apartment-{seed}")
        sim = Simulator(scene, get_protocol("freeview-narrow"))
        gmap = GaussianMap(GaussianMapConfig(), predictor=predictor)
        for f in _explore(sim, rng, cfg.explore_points, cfg.explore_yaws):
            gmap.integrate(f)
        predictor = gmap.predictor
        emb = gmap.embedding()
        grid = scene_grid(emb, cfg.voxel)
        T_al = np.asarray(emb["T_align"])
        items = []
        for goal, T in _goal_samples(scene, sim, emb, rng, cfg.goals_per_scene, cfg.min_mapped):
            hyp = goal_hypotheses(goal, predictor, ccfg)[0]
            kv = kernel_voxels(hyp, dirs, cfg.voxel, cfg.kernel_size)
            p_al = T_al[:3, :3] @ T[:3, 3] + T_al[:3, 3]
            d_al = T_al[:3, :3] @ T[:3, 2]
            items.append((kv, p_al, d_al))
        data.append((grid, items))
    return data


def _train(heads, data: list, dirs: np.ndarray, cfg: TrainCoarseConfig, rng, t_start: float,
           progress: Optional[Callable]) -> tuple[list, list]:
    """Adam on one random goal a step, for ``cfg.steps`` steps or until ``cfg.minutes`` after ``t_start``: the
    loss and whether the top-scored pair is a positive, per step."""
    import torch

    from iglnav_geo.localize.coarse import scene_tensor

    opt = torch.optim.Adam(heads.parameters(), lr=cfg.lr)
    cos_pos = math.cos(math.radians(cfg.pos_angle_deg))
    flat = [(g, it) for g, items in data for it in items]
    losses, top1 = [], []
    it = range(cfg.steps) if progress is None else progress(range(cfg.steps), total=cfg.steps, desc="training")
    for _ in it:
        if time.perf_counter() - t_start > cfg.minutes * 60:
            break
        grid, (kv, p_al, d_al) = flat[int(rng.integers(len(flat)))]
        pos, target = _scored_pairs(grid, p_al, d_al, dirs, cos_pos, cfg, rng)
        S = scene_tensor(grid, heads)
        A = activation_at(S, kv, heads, pos, cfg.out_dim) / torch.from_numpy(kv["mass"].astype(np.float32))[:, None]
        loss = _loss(A, target, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        top1.append(bool(target.reshape(-1)[int(A.reshape(-1).argmax())] > 0))
    return losses, top1


def _scored_pairs(grid: dict, p_al: np.ndarray, d_al: np.ndarray, dirs: np.ndarray, cos_pos: float,
                  cfg: TrainCoarseConfig, rng):
    """The voxels scored in one step (the true camera voxel's neighbourhood and ``cfg.negatives`` random free
    voxels) and the ``(directions, voxels)`` target: 1 at the positives (at least one, the nearest pair)."""
    import torch

    vox = np.floor((p_al - grid["origin"]) / cfg.voxel).astype(np.int64)
    shape = np.array(grid["occ"].shape)
    near = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)]) + vox
    near = near[np.all((near >= 0) & (near < shape), 1)]
    free = np.argwhere(~grid["occ"])
    neg = free[rng.integers(len(free), size=cfg.negatives)]
    pos = np.concatenate([near, neg])
    centres = grid["origin"] + (pos + 0.5) * cfg.voxel
    pos_mask_v = np.linalg.norm(centres - p_al, axis=1) <= max(cfg.pos_radius, cfg.voxel * 0.87)
    pos_mask_d = dirs @ d_al >= cos_pos
    target = torch.from_numpy((pos_mask_d[:, None] & pos_mask_v[None]).astype(np.float32))
    if target.sum() == 0:
        target[int(np.argmax(dirs @ d_al)), int(np.argmin(np.linalg.norm(centres - p_al, axis=1)))] = 1.0
    return pos, target


def _loss(A, target, cfg: TrainCoarseConfig):
    """Focal loss on the activation ``A`` plus ``cfg.ce_weight`` times the softmax cross-entropy towards the
    positives of ``target``."""
    import torch

    prob = torch.sigmoid((A - 0.5) / cfg.temperature)
    pt = torch.where(target > 0, prob, 1 - prob).clamp(1e-6, 1.0)
    alpha = torch.where(target > 0, cfg.focal_alpha, 1 - cfg.focal_alpha)
    focal = (-alpha * (1 - pt) ** cfg.focal_gamma * pt.log()).sum() / target.sum().clamp_min(1.0)
    logp = torch.log_softmax((A / cfg.temperature).reshape(-1), 0)
    ce = -(logp * target.reshape(-1)).sum() / target.sum()
    return focal + cfg.ce_weight * ce
