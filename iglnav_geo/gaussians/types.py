"""The Gaussian container shared by the map, the renderer and the file I/O.

Arrays are numpy (the map's storage) or torch tensors (the renderer's input); :meth:`Gaussians.to_torch` converts.
Shapes (N Gaussians, K = (sh_degree + 1)^2 SH coefficients, C feature channels):
  means     (N, 3)    world positions, metres
  quats     (N, 4)    rotation, quat_wxyz (w, x, y, z) as the 3DGS file stores rot_0..3; normalised on use
  scales    (N, 3)    standard deviations along the local axes, metres (linear; the file stores logs)
  opacities (N,)      in [0, 1] (the file stores logits)
  sh        (N, K, 3) spherical-harmonic colour coefficients; sh[:, 0] is the DC term (rgb = 0.5 + SH_C0 * dc)
  features  (N, C) or None: the per-Gaussian feature vector for the scene embedding
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any, Optional

import numpy as np

from iglnav_geo.geometry.sh import SH_C0


def rgb_to_sh0(rgb):
    """Colour in [0, 1] -> DC SH coefficient."""
    return (rgb - 0.5) / SH_C0


def sh0_to_rgb(dc):
    return dc * SH_C0 + 0.5


@dataclass
class Gaussians:
    means: Any
    quats: Any
    scales: Any
    opacities: Any
    sh: Any
    features: Optional[Any] = None

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None and v.shape[0] != n:
                raise ValueError(f"Gaussians.{f.name} has {v.shape[0]} rows, means has {n}")
        if self.sh.ndim != 3 or self.sh.shape[2] != 3:
            raise ValueError(f"Gaussians.sh has shape {tuple(self.sh.shape)}, expected (N, K, 3)")

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int:
        return int(round(self.sh.shape[1] ** 0.5)) - 1

    @property
    def rgb(self):
        """DC colour in [0, 1] (view-independent part), ``(N, 3)``."""
        return sh0_to_rgb(self.sh[:, 0])

    @classmethod
    def from_rgb(cls, means, quats, scales, opacities, rgb, features=None) -> "Gaussians":
        """Degree-0 Gaussians from colours in [0, 1] (numpy or torch)."""
        sh = rgb_to_sh0(rgb)[:, None, :]
        return cls(means, quats, scales, opacities, sh, features)

    @classmethod
    def empty(cls, sh_degree: int = 0, feature_dim: int = 0) -> "Gaussians":
        k = (sh_degree + 1) ** 2
        return cls(np.zeros((0, 3), np.float32), np.zeros((0, 4), np.float32), np.zeros((0, 3), np.float32),
                   np.zeros((0,), np.float32), np.zeros((0, k, 3), np.float32),
                   np.zeros((0, feature_dim), np.float32) if feature_dim else None)

    def subset(self, index) -> "Gaussians":
        """Rows selected by a boolean mask or an index array."""
        return replace(self, **{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[index])
                                for f in fields(self)})

    def numpy(self) -> "Gaussians":
        def cv(v):
            if v is None or isinstance(v, np.ndarray):
                return v
            return v.detach().cpu().numpy()

        return replace(self, **{f.name: cv(getattr(self, f.name)) for f in fields(self)})

    def to_torch(self, device="cpu", dtype=None) -> "Gaussians":
        import torch

        dtype = dtype or torch.float32

        def cv(v):
            if v is None:
                return None
            if isinstance(v, torch.Tensor):
                return v.to(device=device, dtype=dtype)
            return torch.as_tensor(np.ascontiguousarray(v), device=device, dtype=dtype)

        return replace(self, **{f.name: cv(getattr(self, f.name)) for f in fields(self)})


def concat(parts: list[Gaussians]) -> Gaussians:
    """Concatenate numpy Gaussians (features kept only if every part has them with the same width)."""
    parts = [p.numpy() for p in parts]
    if not parts:
        return Gaussians.empty()
    feats = [p.features for p in parts]
    keep = all(f is not None for f in feats) and len({f.shape[1] for f in feats}) == 1
    return Gaussians(*(np.concatenate([getattr(p, n) for p in parts]) for n in
                       ("means", "quats", "scales", "opacities", "sh")),
                     features=np.concatenate(feats) if keep else None)
