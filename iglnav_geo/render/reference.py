"""Pure-torch reference compositor (slow, obviously correct; autograd gives its backward).

Per screen tile: every pixel of the tile against the tile's depth-sorted Gaussian list, as dense tensors
(pixels x Gaussians): Gaussian falloff, alpha clamped to 0.999 and dropped below 1/255, front-to-back transmittance
by cumulative product, a pixel stops before the Gaussian that would take its transmittance to 1e-4 or below.
The fast path (:mod:`iglnav_geo.render.project_kernels`, :mod:`iglnav_geo.render.composite_kernels`) is held to
this in the tests.
"""
from __future__ import annotations

import numpy as np
import torch

from iglnav_geo.render.project import ALPHA_MAX, ALPHA_MIN, T_MIN, TILE, tile_grid


def composite_torch(means2d: torch.Tensor, conics: torch.Tensor, colors: torch.Tensor, opacities: torch.Tensor,
                    depths: torch.Tensor, offsets: np.ndarray, flat: np.ndarray, width: int, height: int,
                    tile: int = TILE, depth_slopes=None):
    """means2d (M, 2), conics (M, 3), colors (M, 3), opacities (M,), depths (M,), tile lists (offsets, flat)
    -> (colour sum (H, W, C), depth sum (H, W) = sum_i w_i z_i, alpha (H, W) = sum_i w_i), w_i = a_i T_i.
    With ``depth_slopes`` (M, 2) (dz/du, dz/dv) Gaussian i contributes the depth ``z_i + slope . (pixel - mean)``
    at a pixel (its surface depth there) instead of its centre depth ``z_i``."""
    ntx, nty = tile_grid(width, height, tile)
    dt = means2d.dtype
    rows_c, rows_d, rows_a = [], [], []
    flat_t = torch.as_tensor(flat.astype(np.int64))
    for ty in range(nty):
        y0, y1 = ty * tile, min(ty * tile + tile, height)
        tc, td, ta = [], [], []
        for tx in range(ntx):
            x0, x1 = tx * tile, min(tx * tile + tile, width)
            h, w = y1 - y0, x1 - x0
            s, e = int(offsets[ty * ntx + tx]), int(offsets[ty * ntx + tx + 1])
            if e == s:
                tc.append(torch.zeros(h, w, colors.shape[1], dtype=dt))
                td.append(torch.zeros(h, w, dtype=dt))
                ta.append(torch.zeros(h, w, dtype=dt))
                continue
            ids = flat_t[s:e]
            yy, xx = torch.meshgrid(torch.arange(y0, y1, dtype=dt), torch.arange(x0, x1, dtype=dt), indexing="ij")
            px = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)           # (P, 2)
            d = means2d[ids][None, :, :] - px[:, None, :]                     # (P, n, 2)
            cn = conics[ids]
            sigma = 0.5 * (cn[:, 0] * d[..., 0] ** 2 + cn[:, 2] * d[..., 1] ** 2) + cn[:, 1] * d[..., 0] * d[..., 1]
            alpha = (opacities[ids][None, :] * torch.exp(-sigma)).clamp_max(ALPHA_MAX)
            alpha = torch.where((sigma < 0) | (alpha < ALPHA_MIN), torch.zeros_like(alpha), alpha)
            T_incl = torch.cumprod(1.0 - alpha, dim=1)
            keep = (T_incl > T_MIN).to(dt)
            T_excl = torch.cat([torch.ones_like(T_incl[:, :1]), T_incl[:, :-1]], 1)
            wgt = alpha * T_excl * keep                                       # (P, n)
            tc.append((wgt @ colors[ids]).reshape(h, w, -1))
            if depth_slopes is None:
                td.append((wgt @ depths[ids]).reshape(h, w))
            else:
                sl = depth_slopes[ids]
                zpix = depths[ids][None, :] - sl[:, 0][None, :] * d[..., 0] - sl[:, 1][None, :] * d[..., 1]
                td.append((wgt * zpix).sum(1).reshape(h, w))
            ta.append(wgt.sum(1).reshape(h, w))
        rows_c.append(torch.cat(tc, 1))
        rows_d.append(torch.cat(td, 1))
        rows_a.append(torch.cat(ta, 1))
    return torch.cat(rows_c, 0), torch.cat(rows_d, 0), torch.cat(rows_a, 0)
