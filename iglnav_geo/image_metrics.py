"""Image similarity of a render against a photo: PSNR and SSIM over a pixel mask (numpy + OpenCV).

Images are ``(H, W, 3)`` uint8 or float in [0, 1]; ``mask`` ``(H, W)`` bool selects the pixels that count (a
pixel the render leaves empty inside the mask counts with the render's background colour: holes cost).
SSIM is Wang et al. (2004): Gaussian window sigma 1.5, C1 = (0.01)^2, C2 = (0.03)^2 on [0, 1] values, computed on
the luma (ITU-R BT.601) and averaged over the mask.
"""
from __future__ import annotations

from typing import Optional

import numpy as np


def _unit(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    return a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else np.clip(a.astype(np.float64), 0.0, 1.0)


def psnr(a: np.ndarray, b: np.ndarray, mask: Optional[np.ndarray] = None) -> float:
    x, y = _unit(a), _unit(b)
    d2 = (x - y) ** 2
    mse = float(d2[mask].mean()) if mask is not None else float(d2.mean())
    return float(10.0 * np.log10(1.0 / max(mse, 1e-12)))


def ssim(a: np.ndarray, b: np.ndarray, mask: Optional[np.ndarray] = None, sigma: float = 1.5) -> float:
    import cv2

    w = np.array([0.299, 0.587, 0.114])
    x = _unit(a) @ w if np.asarray(a).ndim == 3 else _unit(a)
    y = _unit(b) @ w if np.asarray(b).ndim == 3 else _unit(b)
    blur = lambda z: cv2.GaussianBlur(z, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)  # noqa: E731
    mx, my = blur(x), blur(y)
    sxx = blur(x * x) - mx * mx
    syy = blur(y * y) - my * my
    sxy = blur(x * y) - mx * my
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(s[mask].mean()) if mask is not None else float(s.mean())
