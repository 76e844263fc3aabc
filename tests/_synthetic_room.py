"""Synthetic Gaussian scenes with known geometry for the localization tests (not a test module): textured room
corners (floor + two walls) made of flat Gaussian discs, and cameras looking into them."""
from __future__ import annotations

import numpy as np


def _texture(rng, n=96):
    """A random colour texture with structure at several scales (blobs, edges, squares): ORB / SIFT find corners."""
    import cv2

    img = np.zeros((n, n, 3), np.float32)
    for s, w in ((1, 0.5), (3, 0.3), (8, 0.2)):
        img += w * cv2.GaussianBlur(rng.random((n, n, 3)).astype(np.float32), (0, 0), s)
    for _ in range(40):
        x, y, r = rng.integers(0, n, 2).tolist() + [int(rng.integers(2, 6))]
        img[max(0, y - r):y + r, max(0, x - r):x + r] = rng.random(3)
    img = (img - img.min()) / (img.max() - img.min())
    return img


def corner_room(seed: int = 0, origin=(0.0, 0.0, 0.0), size: float = 1.6, spacing: float = 0.012):
    """Gaussians of a room corner at ``origin``: floor z=0 over [0, size]^2 and walls x=0, y=0 up to ``size``,
    each textured with its own random texture (``seed``)."""
    from iglnav_geo.gaussians.types import Gaussians

    rng = np.random.default_rng(seed)
    g = np.arange(0.0, size, spacing) + spacing / 2
    a, b = np.meshgrid(g, g, indexing="ij")
    a, b = a.ravel(), b.ravel()
    z = np.zeros_like(a)
    pts, cols, quats = [], [], []
    # (points, quaternion wxyz turning local z onto the plane normal)
    planes = [(np.stack([a, b, z], 1), [1.0, 0.0, 0.0, 0.0]),                       # floor, normal +z
              (np.stack([z, a, b], 1), [np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0]),      # wall x=0, normal +x
              (np.stack([a, z, b], 1), [np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0])]     # wall y=0, normal +y
    for P, q in planes:
        tex = _texture(rng)
        n = tex.shape[0]
        iu = np.clip((a / size * n).astype(int), 0, n - 1)
        iv = np.clip((b / size * n).astype(int), 0, n - 1)
        pts.append(P + np.asarray(origin))
        cols.append(tex[iu, iv])
        quats.append(np.tile(q, (len(P), 1)))
    P = np.concatenate(pts).astype(np.float32)
    m = len(P)
    s = np.tile([0.6 * spacing, 0.6 * spacing, 0.1 * spacing], (m, 1)).astype(np.float32)
    return Gaussians.from_rgb(P, np.concatenate(quats).astype(np.float32), s, np.full(m, 0.98, np.float32),
                              np.concatenate(cols).astype(np.float32))


def looking_into(origin=(0.0, 0.0, 0.0), eye=(1.9, 1.6, 1.1), target=(0.5, 0.5, 0.4)):
    """A camera pose (T_world_cam) at ``eye`` looking at ``target`` (both relative to ``origin``)."""
    from iglnav_geo.geometry.se3 import look_at

    o = np.asarray(origin, float)
    return look_at(o + np.asarray(eye, float), o + np.asarray(target, float))


def render_goal(gaussians, camera, T):
    """The goal photo and its depth, rendered at ``T`` (the ground truth)."""
    from iglnav_geo.localize.fine import as_render_gaussians, render_view

    rgb, depth, _ = render_view(as_render_gaussians(gaussians), camera, T)
    return rgb, depth
