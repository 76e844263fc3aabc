"""Procedural textures for the built-in scenes (numpy only, seeded; nothing is downloaded).

Every texture is ``(S, S, 3) uint8`` RGB and tiles seamlessly where it is meant to repeat (noise is made periodic by
construction: it is synthesised in the Fourier domain). Patterns carry enough corners and blobs for ORB/SIFT
matching: wood planks with grain and knots, tiles with grout and speckle, wallpapers with motifs, paintings with
random shapes.
"""
from __future__ import annotations

import numpy as np


def periodic_noise(rng: np.random.Generator, size: int, beta: float = 2.0) -> np.ndarray:
    """Seamless ``(size, size)`` noise in [0, 1] with power spectrum ~ 1/f^beta (made in the Fourier domain)."""
    f = np.fft.fftfreq(size)
    fx, fy = np.meshgrid(f, f)
    r = np.sqrt(fx**2 + fy**2)
    r[0, 0] = 1.0
    spec = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) / r ** (beta / 2.0)
    spec[0, 0] = 0.0
    n = np.real(np.fft.ifft2(spec))
    n -= n.min()
    return n / max(n.max(), 1e-12)


def _colorize(base: np.ndarray, c0, c1) -> np.ndarray:
    c0 = np.asarray(c0, dtype=np.float64)
    c1 = np.asarray(c1, dtype=np.float64)
    return base[..., None] * c1 + (1.0 - base[..., None]) * c0


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(img, 0, 255).astype(np.uint8)


def _random_color(rng: np.random.Generator, lo: float = 40, hi: float = 230) -> np.ndarray:
    return rng.uniform(lo, hi, size=3)


def wood(rng: np.random.Generator, size: int = 512, planks: int = 4) -> np.ndarray:
    """Wooden planks along u: per-plank tint, stretched grain, dark seams, a few knots. Tiles seamlessly."""
    base = _random_color(rng, 90, 190) * np.array([1.0, 0.75, 0.5])
    grain = periodic_noise(rng, size, beta=2.5)
    # stretch grain along u by sampling rows of a squashed noise
    stretched = np.repeat(periodic_noise(rng, size, beta=1.5)[:, ::8], 8, axis=1)[:, :size]
    t = 0.55 * grain + 0.45 * stretched
    img = _colorize(t, base * 0.6, base * 1.15)
    ph = size // planks
    for k in range(planks):
        img[k * ph:(k + 1) * ph] *= rng.uniform(0.8, 1.15)
        img[k * ph:k * ph + 3] *= 0.35  # seam
        # stagger the plank ends
        x = int(rng.integers(0, size))
        img[k * ph:(k + 1) * ph, x:x + 3] *= 0.4
        for _ in range(int(rng.integers(1, 3))):  # knots
            cy, cx = rng.integers(k * ph + 6, (k + 1) * ph - 6), rng.integers(0, size)
            yy, xx = np.mgrid[0:size, 0:size]
            dx = np.minimum(np.abs(xx - cx), size - np.abs(xx - cx))
            d = np.sqrt((dx / 2.0) ** 2 + (yy - cy) ** 2)
            img *= (1.0 - 0.55 * np.exp(-(d / rng.uniform(2.0, 5.0)) ** 2))[..., None]
    return _to_u8(img)


def tiles(rng: np.random.Generator, size: int = 512, n: int = 4) -> np.ndarray:
    """Square tiles with grout, per-tile shade and speckle. Tiles seamlessly."""
    c0, c1 = _random_color(rng, 120, 235), _random_color(rng, 120, 235)
    speck = periodic_noise(rng, size, beta=0.8)
    img = _colorize(speck, c0 * 0.85, c0 * 1.05)
    ts = size // n
    for i in range(n):
        for j in range(n):
            if (i + j) % 2 and rng.random() < 0.6:
                img[i * ts:(i + 1) * ts, j * ts:(j + 1) * ts] = _colorize(
                    speck[i * ts:(i + 1) * ts, j * ts:(j + 1) * ts], c1 * 0.85, c1 * 1.05)
            img[i * ts:(i + 1) * ts, j * ts:(j + 1) * ts] *= rng.uniform(0.85, 1.1)
    g = max(2, size // 128)
    for k in range(n):
        img[k * ts:k * ts + g] = 70
        img[:, k * ts:k * ts + g] = 70
    return _to_u8(img)


def wallpaper(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """Painted wall with a motif (dots, stripes or diamonds) and soft stains. Tiles seamlessly."""
    base = _random_color(rng, 110, 235)
    accent = _random_color(rng, 30, 200)
    noise = periodic_noise(rng, size, beta=2.0)
    img = _colorize(noise, base * 0.88, base * 1.06)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    kind = int(rng.integers(0, 3))
    period = size // int(rng.choice([4, 8]))
    if kind == 0:  # dots on a jittered lattice
        mask = np.zeros((size, size), bool)
        r = period * rng.uniform(0.12, 0.25)
        for cy in range(period // 2, size, period):
            for cx in range(period // 2, size, period):
                jy, jx = rng.uniform(-0.2, 0.2, 2) * period
                mask |= (yy - cy - jy) ** 2 + (xx - cx - jx) ** 2 < r**2
    elif kind == 1:  # stripes of two widths
        w = rng.uniform(0.15, 0.4)
        mask = ((xx % period) / period < w) | (((xx + period / 2) % period) / period < 0.05)
    else:  # diamonds
        mask = (np.abs((xx % period) - period / 2) + np.abs((yy % period) - period / 2)) < period * 0.3
    img[mask] = img[mask] * 0.35 + accent * 0.65
    return _to_u8(img)


def fabric(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """Woven fabric: fine crossing threads over coloured noise. Tiles seamlessly."""
    c = _random_color(rng, 40, 200)
    n = periodic_noise(rng, size, beta=1.2)
    yy, xx = np.mgrid[0:size, 0:size]
    weave = 0.5 + 0.25 * np.sin(2 * np.pi * xx / 8) * np.sin(2 * np.pi * yy / 8)
    return _to_u8(_colorize(0.6 * n + 0.4 * weave, c * 0.6, c * 1.2))


def painting(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A unique 'poster': random rectangles, discs and lines on a gradient, with a dark frame. Not meant to tile."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64) / size
    c0, c1 = _random_color(rng), _random_color(rng)
    img = c0 * (1 - yy[..., None]) + c1 * yy[..., None]
    for _ in range(int(rng.integers(10, 20))):
        col = _random_color(rng, 0, 255)
        kind = rng.integers(0, 3)
        cx, cy = rng.uniform(0, 1, 2)
        s = rng.uniform(0.04, 0.25)
        if kind == 0:
            m = (np.abs(xx - cx) < s) & (np.abs(yy - cy) < s * rng.uniform(0.3, 1.5))
        elif kind == 1:
            m = (xx - cx) ** 2 + (yy - cy) ** 2 < s**2
        else:
            a = rng.uniform(0, np.pi)
            m = (np.abs((xx - cx) * np.sin(a) - (yy - cy) * np.cos(a)) < 0.012) & \
                ((xx - cx) ** 2 + (yy - cy) ** 2 < (2 * s) ** 2)
        img[m] = col
    f = max(3, size // 32)
    img[:f], img[-f:], img[:, :f], img[:, -f:] = 25, 25, 25, 25
    return _to_u8(img)


def plain(color, size: int = 8) -> np.ndarray:
    return np.tile(np.asarray(color, dtype=np.uint8).reshape(1, 1, 3), (size, size, 1))
