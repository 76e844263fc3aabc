"""Map appearance for renders compared with real photos (held-out views, matcher input).

Three pieces, all outside :meth:`GaussianMap.insert`:
  - :func:`render_photo`: the render divided by its alpha where alpha > ``min_alpha`` (colour of what was hit,
    not darkened by partial coverage, nor by the gaps between discs), as uint8.
  - :func:`polish_colours`: after mapping, a few Adam steps on every Gaussian's colour and opacity through the
    differentiable renderer, so that the map rendered at its own frames (alpha-normalised) matches their photos;
    geometry untouched. This is what brings the DEFAULT map (2 cm voxels, stride 4, ~35k Gaussians for 20
    frames) past an Open3D TSDF colour ray cast. Measured by ``iglnav bench map`` (``held_out_views``: every 5th
    of frames 0..99 mapped, registered frames, the colour camera (525.5) rendered at its KinectFusion pose at 6
    held-out frames, 640x480, against the photo over the pixels with depth; Open3D TSDF of the same frames, 1 cm,
    ray cast in the same run), 5 epochs (one step per frame each):
      validation segment 7scenes-redkitchen-300-499 (never tuned on): 27.1 dB / SSIM 0.843 vs the TSDF's
      24.6 / 0.826 (the same map unpolished: 25.0 / 0.797 alpha-normalised, 19.1 / 0.580 raw);
      tuning segment 0..299 (epochs and learning rate chosen here): 24.6 / 0.766 vs 23.7 / 0.757.
    Cost: about 5 forward + backward renders per frame (the polish, not the integration, dominates).
    Tried on the tuning segment and rejected: wider discs for the default map (min in-plane std 0.55-0.85
    voxel: -0.3 to -2 dB), re-fusing every visible Gaussian's colour from each frame by projection, TSDF-style
    (-0.7 dB; -0.3 dB gain-corrected), with per-frame gain compensation against the map (+0.35 dB, but it
    anchors the map to the first frames' exposure: a held-out photo's own exposure differs by 5-15 % here,
    which bounds every method's PSNR near 24-27 dB).
  - :func:`appearance_config`: an opt-in preset: 1 cm voxels, one Gaussian per 2 x 2 pixel block,
    in-plane std at least 0.4 voxel, opacity 0.3 (several Gaussians along a ray blend instead of the first disc
    hiding the rest). Same measurement: validation 26.3 dB / 0.830, tuning 22.6 / 0.741, at 6x the Gaussians
    (203k) and 6-7x the integration time of the default map.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

APPEARANCE_MAP = {"voxel_size": 0.01, "stride": 2, "min_scale_voxels": 0.4}
APPEARANCE_OPACITY = 0.3


def appearance_config(base=None):
    """``(GaussianMapConfig, PredictorConfig)`` for photo-like maps, starting from ``base`` (a map config)."""
    from iglnav_geo.gaussians.map import GaussianMapConfig
    from iglnav_geo.networks.gaussian_predictor import PredictorConfig

    cfg = replace(base or GaussianMapConfig(weights=None), **APPEARANCE_MAP)
    return cfg, PredictorConfig(stride=cfg.stride, feature_dim=cfg.feature_dim, opacity=APPEARANCE_OPACITY)


def appearance_map(base=None):
    """A :class:`GaussianMap` with :func:`appearance_config` (geometric predictor at that opacity)."""
    from iglnav_geo.gaussians.map import GaussianMap
    from iglnav_geo.networks.gaussian_predictor import GaussianPredictor

    cfg, pcfg = appearance_config(base)
    return GaussianMap(cfg, predictor=GaussianPredictor(pcfg))


def render_photo(gaussians, camera, T_world_cam, min_alpha: float = 0.05,
                 background: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rgb uint8 (H, W, 3), depth (H, W), alpha (H, W))``: the alpha-normalised colour render (pixels with
    alpha <= ``min_alpha`` keep the background, black by default)."""
    import torch

    from iglnav_geo.render import rasterize

    with torch.no_grad():
        rgb, depth, alpha, _ = rasterize(gaussians, camera, T_world_cam)
    rgb, depth, alpha = rgb.numpy(), depth.numpy(), alpha.numpy()
    hit = alpha > min_alpha
    out = np.zeros_like(rgb) if background is None else np.broadcast_to(np.asarray(background, rgb.dtype),
                                                                          rgb.shape).copy()
    out[hit] = rgb[hit] / alpha[hit, None]
    return (np.clip(out, 0, 1) * 255 + 0.5).astype(np.uint8), depth, alpha


def polish_colours(gmap, frames, epochs: int = 5, lr: float = 0.03, lr_opacity: float = 0.05,
                   opacity: bool = True, scale: float = 1.0, min_alpha: float = 0.05) -> dict:
    """A photometric polish of a built map's appearance: a few Adam steps on every live Gaussian's colour (and
    opacity) so that the map, rendered at each of ``frames`` (posed RGB-D frames, e.g. the ones it was built
    from) and alpha-normalised as :func:`render_photo` does, matches their photos (L1 over the pixels with depth
    and alpha > ``min_alpha``). Geometry (means, scales, rotations) is left alone. ``epochs`` passes over the
    frames, one step per frame; ``scale`` < 1 renders smaller images (cheaper, coarser).

    Why: the fused colour of a Gaussian is the average of the pixel blocks that fell in its voxel, but a render is
    a blend of several overlapping Gaussians (layers of a noisy surface, disc edges, what shows through between
    discs); fitting the colours through the renderer removes the disc grid and the layer mottling. Colours are
    optimised as logits (they stay in [0, 1]); higher SH bands are zeroed. Returns ``{"steps", "seconds",
    "loss_first", "loss_last", "gaussians"}`` (mean L1 of the first and the last epoch)."""
    import time

    import cv2
    import torch

    from iglnav_geo.geometry.sh import SH_C0
    from iglnav_geo.render import rasterize

    t0 = time.perf_counter()
    slots = gmap.live_slots()
    g = replace(gmap.gaussians(), features=None).to_torch()
    rgb0 = np.clip(g.sh[:, 0].numpy() * SH_C0 + 0.5, 1e-3, 1 - 1e-3)
    col = torch.logit(torch.from_numpy(rgb0).float()).requires_grad_(True)
    o_logit = torch.logit(g.opacities.float().clamp(1e-3, 1 - 1e-3)).requires_grad_(opacity)
    groups = [{"params": [col], "lr": lr}] + ([{"params": [o_logit], "lr": lr_opacity}] if opacity else [])
    optim = torch.optim.Adam(groups)
    targets = []
    for f in frames:
        cam, img, dep = f.camera, f.rgb, f.depth
        if scale != 1.0:
            cam = cam.scaled(scale)
            img = cv2.resize(img, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
            dep = cv2.resize(dep, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
        targets.append((cam, np.asarray(f.T_world_cam, np.float32),
                        torch.from_numpy(img.astype(np.float32) / 255.0), torch.from_numpy(dep > 0)))
    losses = []
    for _ in range(epochs):
        total = 0.0
        for cam, T, img, has_depth in targets:
            optim.zero_grad()
            gg = replace(g, opacities=torch.sigmoid(o_logit))
            rgb, _, alpha, _ = rasterize(gg, cam, T, colors=torch.sigmoid(col))
            hit = (alpha > min_alpha) & has_depth
            if not bool(hit.any()):
                continue
            loss = (rgb[hit] / alpha[hit, None] - img[hit]).abs().mean()
            loss.backward()
            optim.step()
            total += float(loss.detach())
        losses.append(total / max(len(targets), 1))
    with torch.no_grad():
        gmap.set_appearance(slots, torch.sigmoid(col).numpy(),
                            torch.sigmoid(o_logit).numpy() if opacity else None)
    return {"steps": epochs * len(targets), "seconds": time.perf_counter() - t0,
            "loss_first": losses[0] if losses else None, "loss_last": losses[-1] if losses else None,
            "gaussians": int(len(slots))}
