"""Train the GaussianPredictor's residuals on simulator sequences, and measure novel-view PSNR on real data.

One step: in a built-in procedural apartment (``builtin:apartment-SEED``, never the evaluation data) pick a
navigable spot; render K context RGB-D frames from nearby poses and one target view between them with the
simulator's sensor; predict Gaussians from the context frames (network path), render them at the target with the
differentiable renderer and descend on
    L = L1(rgb) + lambda_ssim * (1 - SSIM(rgb)) + lambda_depth * L1(depth, where both are valid).
LPIPS needs pretrained VGG/AlexNet weights that cannot be downloaded here; the structural term is SSIM (11x11
Gaussian window, as in the 3DGS reference training loss) instead.

Evaluation (:func:`novel_view_psnr`): on held-out real frames (7-Scenes redkitchen, Replica office0; training never
sees them) the map of context frames is rendered at a frame between them and compared with the real photo.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.geometry.camera import Camera


@dataclass
class TrainConfig(ConfigBase):
    scenes: tuple = (101, 102, 103, 104)    # builtin apartment seeds trained on
    width: int = 192                        # training view width, pixels
    height: int = 144                       # training view height, pixels
    hfov_deg: float = 70.0                  # training camera horizontal field of view, degrees
    context: int = 2                        # K context frames predict the Gaussians
    baseline: float = 0.12                  # distance between context frames, metres
    steps: int = 400                        # optimisation steps, at most
    max_minutes: float = 50.0               # stop after this many minutes
    lr: float = 1e-3                        # Adam learning rate
    lambda_ssim: float = 0.2                # weight of the SSIM term against L1
    lambda_depth: float = 0.1               # weight of the depth term
    seed: int = 0                           # random seed
    stride: int = 4                         # predictor block size, pixels
    feature_dim: int = 16                   # C, predictor feature channels
    out: str = "runs/weights/gaussian_predictor.pt"   # weights file written (never the shipped weights unless asked)
    log_every: int = 20                     # steps between log lines
    extra: dict = field(default_factory=dict)  # provenance saved with the weights (e.g. "command")


def _ssim(a, b, window: int = 11, sigma: float = 1.5):
    """Mean SSIM of ``(B, 3, H, W)`` images in [0, 1] (Gaussian window, the 3DGS loss's form)."""
    import torch
    import torch.nn.functional as F

    x = torch.arange(window, dtype=a.dtype) - window // 2
    g = torch.exp(-x ** 2 / (2 * sigma ** 2))
    g = (g / g.sum())
    w = (g[:, None] * g[None, :]).expand(a.shape[1], 1, window, window).contiguous()
    pad = window // 2

    def f(t):
        return F.conv2d(t, w, padding=pad, groups=a.shape[1])

    mu_a, mu_b = f(a), f(b)
    s_a = f(a * a) - mu_a ** 2
    s_b = f(b * b) - mu_b ** 2
    s_ab = f(a * b) - mu_a * mu_b
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    m = ((2 * mu_a * mu_b + c1) * (2 * s_ab + c2)) / ((mu_a ** 2 + mu_b ** 2 + c1) * (s_a + s_b + c2))
    return m.mean()


def _pose(pos, yaw, pitch=0.0) -> np.ndarray:
    from iglnav_geo.geometry.se3 import so3_exp

    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam z = world x, cam y = -world z
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.array([0.0, 0.0, yaw])) @ so3_exp(np.array([0.0, pitch, 0.0])) @ R0
    T[:3, 3] = pos
    return T


def sample_views(scene, grid, rng, cfg: TrainConfig):
    """K context poses on a short line and one target pose between them, at eye height, looking roughly along
    the line's normal."""
    xy = grid.sample_navigable(rng, min_clearance=0.3)
    z = grid.floor_z + rng.uniform(0.9, 1.5)
    yaw = rng.uniform(-math.pi, math.pi)
    pitch = rng.uniform(-0.25, 0.35)
    side = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    base = np.array([xy[0], xy[1], z])
    offs = (np.arange(cfg.context) - (cfg.context - 1) / 2) * cfg.baseline
    ctx = [_pose(base + o * side, yaw + rng.normal(0, 0.08), pitch) for o in offs]
    t = rng.uniform(-0.4, 0.4) * cfg.baseline * (cfg.context - 1)
    tgt = _pose(base + t * side + rng.normal(0, 0.03, 3), yaw + rng.normal(0, 0.08), pitch + rng.normal(0, 0.05))
    return ctx, tgt


def render_loss(pred, frames, target, cam: Camera, cfg: TrainConfig, use_network: bool = True):
    """Predict from ``frames`` (list of (rgb, depth, T)), render at ``target`` (rgb, depth, T) -> loss, psnr."""
    import torch

    from iglnav_geo.gaussians.types import Gaussians
    from iglnav_geo.render import rasterize

    rgb = torch.stack([torch.from_numpy(f[0]).permute(2, 0, 1).float() / 255 for f in frames])
    dep = torch.stack([torch.from_numpy(np.ascontiguousarray(f[1], np.float32))[None] for f in frames])
    K = torch.from_numpy(cam.K).float()[None].expand(len(frames), 3, 3)
    T = torch.stack([torch.from_numpy(f[2]).float() for f in frames])
    out = pred(rgb, dep, K, T, use_network=use_network)
    v = out["valid"].reshape(-1)
    g = Gaussians(out["means"].reshape(-1, 3)[v], out["quats"].reshape(-1, 4)[v], out["scales"].reshape(-1, 3)[v],
                  out["opacities"].reshape(-1)[v], out["sh"].reshape(-1, pred.config.sh_k, 3)[v])
    r_rgb, r_dep, alpha, _ = rasterize(g, cam, torch.from_numpy(target[2]).float())
    t_rgb = torch.from_numpy(target[0]).float() / 255
    t_dep = torch.from_numpy(np.ascontiguousarray(target[1], np.float32))
    r_rgb = r_rgb.clamp(0, 1)
    l1 = (r_rgb - t_rgb).abs().mean()
    ssim = _ssim(r_rgb.permute(2, 0, 1)[None], t_rgb.permute(2, 0, 1)[None])
    ok = (t_dep > 0) & (r_dep > 0)
    ld = (r_dep[ok] - t_dep[ok]).abs().mean() if ok.any() else r_dep.sum() * 0
    loss = l1 + cfg.lambda_ssim * (1 - ssim) + cfg.lambda_depth * ld
    mse = ((r_rgb - t_rgb) ** 2).mean().detach()
    return loss, float(10 * torch.log10(1.0 / mse.clamp_min(1e-10)))


def train(cfg: Optional[TrainConfig] = None, progress: Optional[Callable] = None, log: Callable = print) -> dict:
    import torch

    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, PredictorConfig
    from iglnav_geo.sim import load_scene
    from iglnav_geo.sim.navigable import build_navgrid
    from iglnav_geo.sim.sensor import Sensor

    cfg = cfg or TrainConfig()
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    cam = Camera.from_hfov(cfg.width, cfg.height, math.radians(cfg.hfov_deg))
    scenes = [load_scene(f"builtin:apartment-{s}") for s in cfg.scenes]
    grids = [build_navgrid(s, 0.2, 1.5) for s in scenes]
    sensors = [Sensor(s, cam) for s in scenes]
    pred = GaussianPredictor(PredictorConfig(stride=cfg.stride, feature_dim=cfg.feature_dim))
    pred.train()
    opt = torch.optim.Adam([p for p in pred.parameters() if p.requires_grad], lr=cfg.lr)
    t0 = time.perf_counter()
    hist = []
    it = range(cfg.steps)
    if progress is not None:
        it = progress(it, total=cfg.steps, desc="training")
    step = 0
    for step in it:
        k = int(rng.integers(len(scenes)))
        ctx, tgt = sample_views(scenes[k], grids[k], rng, cfg)
        frames = [(*sensors[k].render(T), T) for T in ctx]
        target = (*sensors[k].render(tgt), tgt)
        if min((f[1] > 0).mean() for f in frames) < 0.5:
            continue
        loss, psnr = render_loss(pred, frames, target, cam, cfg, use_network=True)
        with torch.no_grad():
            _, psnr0 = render_loss(pred, frames, target, cam, cfg, use_network=False)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(pred.parameters(), 1.0)
        opt.step()
        hist.append((loss.item(), psnr, psnr0))
        if step % cfg.log_every == 0:
            h = np.array(hist[-cfg.log_every:])
            log(f"step {step} loss {h[:, 0].mean():.4f} psnr {h[:, 1].mean():.2f} "
                f"(geometric base {h[:, 2].mean():.2f})")
        if time.perf_counter() - t0 > cfg.max_minutes * 60:
            break
    pred.eval()
    pred.trained = True
    h = np.array(hist) if hist else np.zeros((0, 3))
    tail = h[-max(1, len(h) // 5):]
    meta = {"config": cfg.to_dict(), "steps_done": int(len(hist)), "seconds": time.perf_counter() - t0,
            "train_psnr_last": float(tail[:, 1].mean()) if len(tail) else None,
            "train_psnr_base_last": float(tail[:, 2].mean()) if len(tail) else None,
            "command": cfg.extra.get("command", "")}
    Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
    pred.save(cfg.out, meta=meta)
    return meta


def novel_view_psnr(pred, ds, triples, scale: float = 0.5, use_network: Optional[bool] = None) -> dict:
    """Mean PSNR (dB) of the target frame of each ``(context indices..., target index)`` rendered from the
    Gaussians of its context frames (the real photo as reference, pixels the map covers)."""
    import cv2
    import torch

    from iglnav_geo.gaussians.types import Gaussians, concat
    from iglnav_geo.render import rasterize

    vals = []
    for tr in triples:
        *ctx, t = tr
        f_t = ds[t]
        cam = f_t.camera.scaled(scale)
        with torch.inference_mode():
            parts = [Gaussians(**pred.predict_frame(ds[i].rgb, ds[i].depth, ds[i].camera.K, ds[i].T_world_cam,
                                                    use_network=use_network)) for i in ctx]
            g = concat(parts)
            rgb, _, alpha, _ = rasterize(g, cam, f_t.T_world_cam)
        ref = cv2.resize(f_t.rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA).astype(np.float64) / 255
        r = rgb.numpy().clip(0, 1).astype(np.float64)
        m = alpha.numpy() > 0.5
        mse = ((r - ref) ** 2)[m].mean()
        vals.append(10 * math.log10(1.0 / max(mse, 1e-10)))
    return {"psnr_db": float(np.mean(vals)), "per_target": [float(v) for v in vals], "targets": len(vals)}


# held-out real data for the README table: (context..., target) index triples
EVAL_SETS = {
    "7scenes-redkitchen": [(i, i + 20, i + 10) for i in (0, 60, 120, 180, 240)],
    "replica-office0": [(0, 2, 1), (1, 3, 2)],
}


def evaluate(weights: Optional[str], data_root: Optional[str] = None) -> dict:
    """Novel-view PSNR of the untrained (geometric) and the trained predictor on :data:`EVAL_SETS`."""
    import os

    from iglnav_geo.data import open_dataset
    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, load_predictor

    root = Path(data_root or os.environ.get("IGLNAV_SHARED_DATA",
                                            Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    trained = load_predictor(weights) if weights else None
    res = {}
    for name, triples in EVAL_SETS.items():
        p = root / name
        if not p.exists():
            continue
        ds = open_dataset(p)
        base = GaussianPredictor(trained.config if trained is not None else None).eval()
        res[name] = {"untrained": novel_view_psnr(base, ds, triples, use_network=False)}
        if trained is not None:
            res[name]["trained"] = novel_view_psnr(trained, ds, triples, use_network=True)
    return res
