"""Feed-forward pixel-aligned Gaussian prediction (IGL-Nav Sec. 3.2), as residuals on a geometric initialisation.

One Gaussian per ``stride x stride`` pixel block of an RGB-D frame. The *geometric base* of a block is:
  position  the back-projection of the block's sampled pixel (u, v) = (bx*s + s//2, by*s + s//2) at its depth
  scale     ``scale_mult * s * depth / f`` in the surface plane (the block's footprint; f = (fx + fy) / 2),
            ``flat_ratio`` times that along the normal: a disc
  rotation  the disc's axis (local z) along the surface normal from the depth image's central differences
            (facing the camera where the neighbourhood is invalid or crosses a depth jump)
  opacity   ``opacity`` (high: 0.95)
  colour    the block's mean colour as the SH DC term, higher SH bands zero
  features  a soft colour histogram: softmax over C fixed prototype colours (a deterministic, view-independent
            descriptor, so the scene embedding means something before any training)
The network (a small UNet encoder E on normalised RGB + depth + validity, and a head H of conv layers) predicts
residuals on every one of these: (du, dv) in strides, log-depth, opacity logit, log-scales (3), a quaternion
increment (4), SH coefficients (3K) and features (C). H's last layer is zero-initialised, so an untrained
predictor returns exactly the geometric base; :meth:`GaussianPredictor.forward` skips E and H entirely while
``trained`` is False (the cheap path), and the tests check that running them gives the same Gaussians.

Shapes: B frames, H x W pixels, h = H // s, w = W // s, M = h * w Gaussians per frame, K = (sh_degree + 1)^2.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from iglnav_geo.config import ConfigBase
from iglnav_geo.geometry.se3_torch import quat_wxyz_from_z_axis, quat_wxyz_mul, rot_to_quat_wxyz
from iglnav_geo.geometry.sh import SH_C0
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "gaussian_predictor.pt"


@dataclass
class PredictorConfig(ConfigBase):
    """The Gaussian predictor: a geometric base per pixel block plus the UNet's bounded residuals."""

    stride: int = 4                 # one Gaussian per stride x stride pixel block (pixels)
    feature_dim: int = 16           # C, feature channels per Gaussian
    sh_degree: int = 0              # spherical-harmonics degree of the colour, 0..3 (the PLY layout holds up to 3)
    channels: tuple = (16, 32, 64)  # UNet channel widths per level
    opacity: float = 0.95           # opacity of a geometric-base Gaussian
    scale_mult: float = 0.5         # base in-plane std = scale_mult * the block's footprint
    flat_ratio: float = 0.1         # base std along the surface normal / in-plane std (surface-aligned discs)
    drop_edges: bool = True         # no Gaussians at depth discontinuities (mixed pixels) or isolated pixels
    max_depth: float = 10.0         # deeper pixels give no Gaussian, metres
    max_uv_residual: float = 0.5    # largest residual of the pixel position, strides
    max_logdepth_residual: float = 0.05  # largest residual of log depth
    max_logscale_residual: float = 0.4   # largest residual of log scale (scales change by at most x1.5)
    depth_norm: float = 3.0         # network input depth = depth / depth_norm (metres)
    feature_sigma: float = 0.2      # soft colour histogram bandwidth (RGB in [0, 1])
    feature_seed: int = 0           # seed of the prototype colours of the features

    @property
    def sh_k(self) -> int:
        return (self.sh_degree + 1) ** 2

    @property
    def out_channels(self) -> int:
        return 2 + 1 + 1 + 3 + 4 + 3 * self.sh_k + self.feature_dim


def prototype_colours(cfg: PredictorConfig) -> np.ndarray:
    """``(C, 3)`` fixed prototype colours in [0, 1]: the 8 cube corners shrunk to [0.1, 0.9] (a stable core),
    then seeded uniform samples."""
    c = cfg.feature_dim
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64) * 0.8 + 0.1
    rest = np.random.default_rng(cfg.feature_seed).uniform(0.05, 0.95, size=(max(0, c - 8), 3))
    return np.concatenate([corners, rest])[:c].astype(np.float32)


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.GroupNorm(min(8, cout), cout), nn.ReLU(inplace=True))


class UNetEncoder(nn.Module):
    """E: ``(B, 5, h, w)`` (normalised RGB, depth, validity) -> ``(B, channels[0], h, w)`` features."""

    def __init__(self, cin: int, channels: tuple):
        super().__init__()
        ch = list(channels)
        self.inc = nn.Sequential(_conv(cin, ch[0]), _conv(ch[0], ch[0]))
        self.down = nn.ModuleList([nn.Sequential(_conv(ch[i], ch[i + 1], 2), _conv(ch[i + 1], ch[i + 1]))
                                   for i in range(len(ch) - 1)])
        self.up = nn.ModuleList([_conv(ch[i + 1] + ch[i], ch[i]) for i in reversed(range(len(ch) - 1))])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = [self.inc(x)]
        for d in self.down:
            skips.append(d(skips[-1]))
        y = skips.pop()
        for u in self.up:
            s = skips.pop()
            y = F.interpolate(y, size=s.shape[-2:], mode="bilinear", align_corners=False)
            y = u(torch.cat([y, s], 1))
        return y


class GaussianHead(nn.Module):
    """H: features ``(B, c, h, w)`` -> residuals ``(B, out_channels, h, w)``; the last layer starts at zero."""

    def __init__(self, cin: int, cout: int, hidden: int = 32):
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(cin, hidden, 3, 1, 1), nn.ReLU(inplace=True),
                                  nn.Conv2d(hidden, hidden, 1), nn.ReLU(inplace=True))
        self.out = nn.Conv2d(hidden, cout, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(x))


class GaussianPredictor(nn.Module):
    """Pixel-aligned Gaussians from RGB-D frames: geometric base + learned residuals (zero until trained)."""

    def __init__(self, config: Optional[PredictorConfig] = None):
        super().__init__()
        self.config = cfg = config or PredictorConfig()
        if cfg.stride < 1 or cfg.feature_dim < 0 or not (0 <= cfg.sh_degree <= 3):
            raise ValueError(f"invalid PredictorConfig {cfg}")
        self.encoder = UNetEncoder(5, cfg.channels)
        self.head = GaussianHead(cfg.channels[0], cfg.out_channels)
        self.register_buffer("prototypes", torch.from_numpy(prototype_colours(cfg)), persistent=False)
        self.trained = False  # True once weights are loaded (or training ran): then E and H are evaluated

    # ------------------------------------------------------------------ weights
    @classmethod
    def load(cls, path: Union[str, Path]) -> "GaussianPredictor":
        from iglnav_geo.errors import DataError

        expected = "a .pt weights file written by iglnav train gaussians"
        try:
            ckpt = torch.load(str(path), map_location="cpu", weights_only=False)
        except Exception as e:  # torch raises ValueError, RuntimeError, UnpicklingError, EOFError... on non-weights
            raise DataError(f"not a torch weights file ({type(e).__name__}: {str(e).splitlines()[0][:80]})",
                            str(path), expected) from None
        if not isinstance(ckpt, dict) or not {"config", "state_dict"} <= set(ckpt):
            keys = sorted(ckpt)[:5] if isinstance(ckpt, dict) else type(ckpt).__name__
            raise DataError(f"weights file holds {keys}, not a predictor checkpoint", str(path),
                            expected + " (keys 'config' and 'state_dict')")
        try:
            model = cls(PredictorConfig.from_dict(ckpt["config"]))
            model.load_state_dict(ckpt["state_dict"])
        except (TypeError, ValueError, RuntimeError, KeyError) as e:
            raise DataError(f"weights do not fit the Gaussian predictor ({str(e).splitlines()[0][:80]})",
                            str(path), expected) from None
        model.trained = True
        model.meta = ckpt.get("meta", {})
        return model.eval()

    def save(self, path: Union[str, Path], meta: Optional[dict] = None) -> None:
        from iglnav_geo.io_utils import atomic_path

        with atomic_path(path) as tmp:
            torch.save({"config": self.config.to_dict(), "state_dict": self.state_dict(), "meta": meta or {}},
                       str(tmp))

    # ------------------------------------------------------------------ pieces
    def subsample(self, rgb: torch.Tensor, depth: torch.Tensor):
        """rgb ``(B, 3, H, W)`` in [0, 1], depth ``(B, 1, H, W)`` metres -> block colour ``(B, 3, h, w)``,
        sampled depth ``(B, 1, h, w)``, pixel coordinates u ``(w,)`` and v ``(h,)`` of the sampled pixels."""
        s = self.config.stride
        h, w = depth.shape[-2] // s, depth.shape[-1] // s
        rgb_s = F.avg_pool2d(rgb[..., :h * s, :w * s], s) if s > 1 else rgb
        d_s = depth[..., s // 2::s, s // 2::s][..., :h, :w]
        u = torch.arange(w, dtype=rgb.dtype, device=rgb.device) * s + s // 2
        v = torch.arange(h, dtype=rgb.dtype, device=rgb.device) * s + s // 2
        return rgb_s, d_s, u, v

    def subsample_numpy(self, rgb: np.ndarray, depth: np.ndarray):
        """:meth:`subsample` for one numpy frame (rgb ``(H, W, 3)`` uint8, depth ``(H, W)``), block means taken on
        the uint8 image with OpenCV's area filter (the frame path's cost is dominated by this otherwise)."""
        import cv2

        s = self.config.stride
        H, W = depth.shape
        h, w = H // s, W // s
        img = np.ascontiguousarray(rgb[:h * s, :w * s])
        small = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if s > 1 else img
        rgb_s = torch.from_numpy(small).permute(2, 0, 1)[None].float().div_(255.0)
        d_s = torch.from_numpy(np.ascontiguousarray(depth[s // 2::s, s // 2::s][:h, :w], dtype=np.float32))
        u = torch.arange(w, dtype=torch.float32) * s + s // 2
        v = torch.arange(h, dtype=torch.float32) * s + s // 2
        return rgb_s, d_s[None, None], u, v

    def base_features(self, rgb_s: torch.Tensor) -> torch.Tensor:
        """``(B, 3, h, w)`` colours -> ``(B, C, h, w)`` soft colour histogram (sums to 1 over C)."""
        if self.config.feature_dim == 0:
            return rgb_s.new_zeros((rgb_s.shape[0], 0) + tuple(rgb_s.shape[-2:]))
        p = self.prototypes  # (C, 3)
        cross = torch.einsum("kc,bchw->bkhw", p, rgb_s)
        d2 = (rgb_s * rgb_s).sum(1, keepdim=True) - 2 * cross + (p * p).sum(1)[None, :, None, None]
        return torch.softmax(d2 * (-0.5 / self.config.feature_sigma ** 2), dim=1)  # (B, C, h, w)

    def surface_rotation(self, uu, vv, d, valid, fx, fy, cx, cy) -> torch.Tensor:
        """Camera-frame rotations ``(B, M, 4)`` (and the ``(B, h, w)`` mask of smooth neighbourhoods) taking
        the disc axis e_z to the surface normal, from central
        differences of the back-projected block grid ``(B, h, w)``; where a neighbour is invalid or across a
        depth jump (> 10 %) the disc faces the camera (normal = the viewing ray)."""
        P = torch.stack([(uu - cx) / fx * d, (vv - cy) / fy * d, d], 1)  # (B, 3, h, w)
        Pp = F.pad(P, (1, 1, 1, 1), mode="replicate")
        dp = F.pad(d[:, None], (1, 1, 1, 1), mode="replicate")[:, 0]
        dx = Pp[:, :, 1:-1, 2:] - Pp[:, :, 1:-1, :-2]
        dy = Pp[:, :, 2:, 1:-1] - Pp[:, :, :-2, 1:-1]
        n = torch.cross(dx, dy, dim=1)
        ok = valid & (dp[:, 1:-1, 2:] > 0) & (dp[:, 1:-1, :-2] > 0) & (dp[:, 2:, 1:-1] > 0) & (dp[:, :-2, 1:-1] > 0)
        ok &= ((dp[:, 1:-1, 2:] - dp[:, 1:-1, :-2]).abs() < 0.1 * d) & ((dp[:, 2:, 1:-1] - dp[:, :-2, 1:-1]).abs()
                                                                          < 0.1 * d)
        nn2 = (n * n).sum(1)
        ok &= nn2 > 1e-24
        ray = torch.stack([(uu - cx) / fx, (vv - cy) / fy, torch.ones_like(uu)], 1)
        n = torch.where(ok[:, None], n * torch.rsqrt(nn2.clamp_min(1e-24))[:, None],
                        ray * torch.rsqrt((ray * ray).sum(1, keepdim=True)))
        n = n * torch.where(n[:, 2:3] < 0, -1.0, 1.0)  # the hemisphere of +z: a stable half-way quaternion
        q = quat_wxyz_from_z_axis(n.movedim(1, -1))  # (B, h, w, 4)
        return q.reshape(q.shape[0], -1, 4), ok

    def residuals(self, rgb_s: torch.Tensor, d_s: torch.Tensor) -> torch.Tensor:
        """E then H on the subsampled inputs -> ``(B, out_channels, h, w)``."""
        valid = (d_s > 0).to(rgb_s.dtype)
        x = torch.cat([(rgb_s - 0.45) / 0.25, d_s / self.config.depth_norm, valid], 1)
        return self.head(self.encoder(x))

    # ------------------------------------------------------------------ forward
    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, T_world_cam: torch.Tensor,
                use_network: Optional[bool] = None) -> dict:
        """Per-block Gaussians in the world frame.

        rgb ``(B, 3, H, W)`` float in [0, 1]; depth ``(B, 1, H, W)`` metres (0 invalid); K ``(B, 3, 3)``;
        T_world_cam ``(B, 4, 4)``. ``use_network`` defaults to ``self.trained``.
        Returns a dict of ``(B, M, ...)`` tensors: means (3), quats (4, wxyz), scales (3), opacities (),
        sh (K, 3), features (C), valid () bool, and "uv" (M, 2) the sampled pixel of each block.
        """
        rgb_s, d_s, u, v = self.subsample(rgb, depth)
        return self.from_blocks(rgb_s, d_s, u, v, K, T_world_cam, use_network)

    def from_blocks(self, rgb_s: torch.Tensor, d_s: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
                    K: torch.Tensor, T_world_cam: torch.Tensor, use_network: Optional[bool] = None) -> dict:
        """:meth:`forward` after :meth:`subsample` (rgb_s ``(B, 3, h, w)``, d_s ``(B, 1, h, w)``, u ``(w,)``,
        v ``(h,)``)."""
        cfg = self.config
        use_network = self.trained if use_network is None else use_network
        B = rgb_s.shape[0]
        h, w = d_s.shape[-2:]
        dt = rgb_s.dtype
        K = K.to(dt)
        T = T_world_cam.to(dt)
        fx, fy, cx, cy = (K[:, 0, 0, None, None], K[:, 1, 1, None, None], K[:, 0, 2, None, None],
                          K[:, 1, 2, None, None])
        uu = u[None, None, :].expand(B, h, w)
        vv = v[None, :, None].expand(B, h, w)
        d = d_s[:, 0]
        valid = (d > 0) & (d < cfg.max_depth) & torch.isfinite(d)
        d = torch.where(valid, d, torch.zeros_like(d))
        dc = (rgb_s - 0.5) / SH_C0  # (B, 3, h, w)
        feat = self.base_features(rgb_s)
        log_s = torch.log(torch.clamp(cfg.scale_mult * cfg.stride * d * 2.0 / (fx + fy), min=1e-6))
        log_scale = torch.stack([log_s, log_s, log_s + float(np.log(cfg.flat_ratio))], 1)  # (B, 3, h, w)
        q_disc, smooth = self.surface_rotation(uu, vv, d, valid, fx, fy, cx, cy)  # (B, M, 4), (B, h, w)
        if cfg.drop_edges:  # mixed "flying" pixels at depth jumps float in free space: no Gaussian there
            valid = valid & smooth
        logit_o = torch.full_like(d, float(np.log(cfg.opacity / (1 - cfg.opacity))))
        q_local = q_disc
        sh = dc[:, None]
        if cfg.sh_k > 1:
            sh = torch.cat([sh, dc.new_zeros((B, cfg.sh_k - 1, 3, h, w))], 1)  # (B, K, 3, h, w)
        if use_network:
            r = self.residuals(rgb_s, d_s)
            i = 0

            def take(n):
                nonlocal i
                out = r[:, i:i + n]
                i += n
                return out

            duv, dlogd, dop, dls, dq = take(2), take(1), take(1), take(3), take(4)
            dsh, dfeat = take(3 * cfg.sh_k), take(cfg.feature_dim)
            # bounded residuals (slope 1 at zero, so a zero head is still exactly the geometric base)
            duv = cfg.max_uv_residual * torch.tanh(duv / cfg.max_uv_residual)
            dlogd = cfg.max_logdepth_residual * torch.tanh(dlogd / cfg.max_logdepth_residual)
            dls = cfg.max_logscale_residual * torch.tanh(dls / cfg.max_logscale_residual)
            uu = uu + duv[:, 0] * cfg.stride
            vv = vv + duv[:, 1] * cfg.stride
            d = d * torch.exp(dlogd[:, 0])
            logit_o = logit_o + dop[:, 0]
            log_scale = log_scale + dls
            q_res = dq.permute(0, 2, 3, 1).reshape(B, -1, 4).clone()
            q_res[..., 0] += 1.0
            q_local = quat_wxyz_mul(q_disc, q_res * torch.rsqrt((q_res * q_res).sum(-1, keepdim=True).clamp_min(1e-24)))
            sh = sh + dsh.reshape(B, cfg.sh_k, 3, h, w)
            feat = feat + dfeat
        pc = torch.stack([(uu - cx) / fx * d, (vv - cy) / fy * d, d], -1).reshape(B, -1, 3)  # (B, M, 3)
        means = pc @ T[:, :3, :3].transpose(1, 2) + T[:, None, :3, 3]
        q_cam = rot_to_quat_wxyz(T[:, :3, :3])[:, None].expand(B, h * w, 4)
        quats = quat_wxyz_mul(q_cam, q_local)
        return {
            "means": means,
            "quats": quats,
            "scales": torch.exp(log_scale).permute(0, 2, 3, 1).reshape(B, -1, 3),
            "opacities": torch.sigmoid(logit_o).reshape(B, -1),
            "sh": sh.permute(0, 3, 4, 1, 2).reshape(B, -1, cfg.sh_k, 3),
            "features": feat.permute(0, 2, 3, 1).reshape(B, h * w, cfg.feature_dim),  # -1 is ambiguous at 0 channels
            "valid": valid.reshape(B, -1),
            "uv": torch.stack([u[None, :].expand(h, w), v[:, None].expand(h, w)], -1).reshape(-1, 2),
        }

    @torch.inference_mode()
    def predict_frame(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                      use_network: Optional[bool] = None):
        """One frame, numpy in (rgb ``(H, W, 3)`` uint8, depth ``(H, W)`` float32 m, K ``(3, 3)``, T ``(4, 4)``),
        a dict of numpy float32 arrays out, valid blocks only: means (M, 3), quats (M, 4, wxyz), scales (M, 3),
        opacities (M,), sh (M, K, 3), features (M, C) or None; the fields of
        :class:`~iglnav_geo.gaussians.types.Gaussians` (``Gaussians(**out)``): the predictor knows nothing of the
        map or its container."""
        rgb_s, d_s, u, v = self.subsample_numpy(rgb, depth)
        out = self.from_blocks(rgb_s, d_s, u, v, torch.from_numpy(np.asarray(K, np.float32))[None],
                               torch.from_numpy(np.asarray(T_world_cam, np.float32))[None], use_network=use_network)
        m = out["valid"][0]
        feats = out["features"][0][m].numpy() if self.config.feature_dim else None
        return {"means": out["means"][0][m].numpy(), "quats": out["quats"][0][m].numpy(),
                "scales": out["scales"][0][m].numpy(), "opacities": out["opacities"][0][m].numpy(),
                "sh": out["sh"][0][m].numpy(), "features": feats}


def load_predictor(weights: Union[str, Path, None] = "default",
                   config: Optional[PredictorConfig] = None) -> GaussianPredictor:
    """``weights``: a path, ``"default"`` (the shipped file if present, else untrained) or None (untrained)."""
    if weights == "default":
        weights = DEFAULT_WEIGHTS if DEFAULT_WEIGHTS.is_file() else None
    if weights is None:
        return GaussianPredictor(config).eval()
    path = Path(weights)
    if not path.is_file():
        from iglnav_geo.errors import DataError

        raise DataError("predictor weights not found", str(path), "a .pt file written by iglnav train gaussians")
    return GaussianPredictor.load(path)
