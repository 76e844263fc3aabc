"""The fine stage's views of the map: the goal photo's camera, renders at chosen poses, depth lookups, and the
viewpoints it renders from (around the estimate, and further out for a start that may be far off)."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from iglnav_geo.errors import CameraError, DataError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.localize.types import GoalImage


def goal_camera(goal: GoalImage, default_hfov_deg: float = 60.0) -> tuple[Camera, bool]:
    """The goal photo's camera and whether it is known. Unknown: centred, square pixels, the hint's (or the
    default) horizontal field of view."""
    rgb = check_goal(goal)
    h, w = rgb.shape[:2]
    if goal.camera is not None:
        if (goal.camera.width, goal.camera.height) != (w, h):
            raise CameraError(f"goal camera is {goal.camera.width}x{goal.camera.height} but the photo is {w}x{h}",
                              f"goal '{goal.name}' camera", "the photo's size")
        return goal.camera, True
    hfov = goal.hfov_hint if goal.hfov_hint is not None else math.radians(default_hfov_deg)
    return Camera.from_hfov(w, h, float(hfov)), False


def check_goal(goal: GoalImage) -> np.ndarray:
    rgb = np.asarray(goal.rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0 or rgb.dtype != np.uint8:
        raise DataError(f"goal photo has shape {rgb.shape} and dtype {rgb.dtype}", f"goal '{goal.name}'",
                        "an (H, W, 3) uint8 RGB image")
    if goal.depth is not None and np.asarray(goal.depth).shape != rgb.shape[:2]:
        raise DataError(f"goal depth is {np.asarray(goal.depth).shape[::-1]} but the photo is {rgb.shape[1::-1]}",
                        f"goal '{goal.name}' depth", "a depth image of the photo's size")
    return rgb


def as_render_gaussians(gaussians):
    """Gaussians as detached float32 CPU torch tensors (what :func:`render_view` takes), without the per-Gaussian
    ``features`` (the renderer does not read them; culling would copy them for every localization) and without
    the spherical-harmonics bands that are zero for every Gaussian (a PLY holds degree 3 for its viewers, a map
    of degree-0 colour pads it with zeros: the render is the same, at half the cost of the culling and render)."""
    import torch

    g = gaussians if isinstance(gaussians.means, torch.Tensor) else gaussians.to_torch()
    out = type(g)(**{k: (None if v is None or k == "features" else v.detach().float()) for k, v in vars(g).items()})
    k = sh_bands_used(out.sh)
    if k < out.sh.shape[1]:
        out.sh = out.sh[:, :k].contiguous()
    return out


def sh_bands_used(sh) -> int:
    """The coefficients of ``sh`` ``(N, K, 3)`` up to the end of its highest band with a non-zero value: 1, 4, 9
    or 16 (at most K)."""
    K = int(sh.shape[1])
    if K <= 1 or sh.shape[0] == 0:
        return K
    nz = (sh[:, 1:] != 0).any(2).any(0)           # per coefficient after the DC one
    last = int(nz.nonzero().max()) + 1 if bool(nz.any()) else 0
    deg = math.isqrt(last)                          # the band holding coefficient ``last``
    return min(K, (deg + 1) ** 2)


def render_view(g, camera: Camera, T_world_cam: np.ndarray, backend: str = "auto", depth_mode: str = "surface",
                min_alpha: float = 0.5):
    """Render at ``T_world_cam``: (rgb (H, W, 3) uint8, depth (H, W) float32 metres with 0 where the map covers
    less than ``min_alpha``, coverage mask (H, W) bool)."""
    import torch

    from iglnav_geo.render import rasterize

    with torch.no_grad():
        rgb, depth, alpha, _ = rasterize(g, camera, torch.as_tensor(np.asarray(T_world_cam), dtype=torch.float32),
                                         backend=backend, depth_mode=depth_mode)
    cover = alpha.numpy() >= min_alpha
    d = np.where(cover, depth.numpy(), 0.0).astype(np.float32)
    rgb8 = (rgb.clamp(0, 1).numpy() * 255.0 + 0.5).astype(np.uint8)
    return rgb8, d, cover & (d > 0)


def render_depth_bias(g, camera: Camera, T: np.ndarray, depth: np.ndarray, gate_m: float = 0.03,
                      max_points: int = 50000) -> float:
    """How far the rendered surface lies in front of the map's disc centres: the median of (a centre's depth -
    the rendered depth at its pixel) over the centres within ``gate_m`` of the render (0 when too few). Opaque
    overlapping discs render the nearest layer: on 7-Scenes maps 1.1-1.3 cm in front of the median centre."""
    from iglnav_geo.localize.icp import as_float32

    means = as_float32(g.means)
    if len(means) > max_points:
        means = means[:: int(math.ceil(len(means) / max_points))]
    c = (means - np.asarray(T[:3, 3], np.float32)) @ np.asarray(T[:3, :3], np.float32)
    uv, z = camera.project(c)
    ok = (z > 0) & camera.in_image(uv)
    iu = np.rint(uv[ok, 0]).astype(int).clip(0, camera.width - 1)
    iv = np.rint(uv[ok, 1]).astype(int).clip(0, camera.height - 1)
    d = depth[iv, iu]
    dz = z[ok] - d
    sel = (d > 0) & (np.abs(dz) < gate_m)
    return float(np.median(dz[sel])) if sel.sum() >= 100 else 0.0


def wide_camera(cam: Camera, margin_deg: float) -> Optional[Camera]:
    """``cam`` with its view widened by ``margin_deg`` on every side (same centre ray and focal): a render that
    still covers the goal's view when the start is turned away from it. None when ``margin_deg`` is 0."""
    if margin_deg <= 0:
        return None

    def side(f, c, n):
        lo = math.atan((c + 0.5) / f) + math.radians(margin_deg)
        hi = math.atan((n - 0.5 - c) / f) + math.radians(margin_deg)
        lo, hi = min(lo, math.radians(80)), min(hi, math.radians(80))
        return f * math.tan(lo), f * math.tan(hi)
    l, r = side(cam.fx, cam.cx, cam.width)
    t, b = side(cam.fy, cam.cy, cam.height)
    w, h = int(math.ceil(l + r)), int(math.ceil(t + b))
    return Camera(w, h, cam.fx, cam.fy, l - 0.5, t - 0.5)


def resize_goal(rgb: np.ndarray, depth: Optional[np.ndarray], camera: Camera, scale: float):
    import cv2

    if scale == 1.0:
        return rgb, depth, camera
    cam = camera.scaled(scale)
    rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    if depth is not None:
        depth = cv2.resize(np.asarray(depth, np.float32), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
    return rgb, depth, cam


def sample_depth(depth: np.ndarray, uv: np.ndarray, max_jump: Optional[float] = None, *,
                 max_rel_jump: Optional[float] = None) -> np.ndarray:
    """Depth at the nearest pixel of each ``uv`` (N, 2); 0 where invalid, outside, or at a depth edge (the match
    may sit on either surface): where the 3x3 neighbourhood spans more than ``max_jump`` metres or, given
    ``max_rel_jump`` instead, not less than ``max_rel_jump`` x the centre pixel's depth (a test that scales with
    the depth noise). Exactly one of the two is given."""
    if (max_jump is None) == (max_rel_jump is None):
        from iglnav_geo.errors import ConfigError

        raise ConfigError("sample_depth needs one edge test", "max_jump / max_rel_jump",
                          "exactly one of max_jump (metres) and max_rel_jump (a fraction of the depth)")
    h, w = depth.shape
    iu = np.rint(uv[:, 0]).astype(int)
    iv = np.rint(uv[:, 1]).astype(int)
    ok = (iu >= 1) & (iu < w - 1) & (iv >= 1) & (iv < h - 1)
    out = np.zeros(len(uv), np.float64)
    if not ok.any():
        return out
    iu, iv = iu[ok], iv[ok]
    win = np.stack([depth[iv + dv, iu + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)], 1).astype(np.float64)
    spread = win.max(1) - win.min(1)
    if max_rel_jump is None:
        valid = (win > 0).all(1) & (spread <= max_jump)
    else:
        valid = (win > 0).all(1) & (spread < max_rel_jump * np.maximum(win[:, 4], 1e-6))
    out[np.flatnonzero(ok)[valid]] = win[valid, 4]
    return out


def viewpoints_around(T: np.ndarray, n: int, offset: float, radius: float) -> list[np.ndarray]:
    """``T`` and ``n - 1`` viewpoints sideways / up-down of it, each turned to look at the point ``radius`` ahead."""
    out = [np.asarray(T, np.float64)]
    dirs = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (0.7, 0.7), (-0.7, -0.7)]
    ang = math.atan2(offset, radius)
    for k in range(n - 1):
        dx, dy = dirs[k % len(dirs)]
        # camera moves by (dx, dy) * offset in its own x / y, and turns back towards the point on its axis:
        # a move along +x needs a rotation about -y, a move along +y one about +x
        xi = np.array([dx * offset, dy * offset, 0.0, dy * ang, -dx * ang, 0.0])
        out.append(out[0] @ se3.se3_exp(xi))
    return out


def retry_viewpoints(T: np.ndarray, offset: float, radius: float, turn_deg: float) -> list[np.ndarray]:
    """Views further around ``T`` for a start that may be far off: moved ``offset`` sideways (camera x, each turned
    back to the point ``radius`` ahead), forwards and backwards (camera z), turned ``turn_deg`` left and right in
    place, and moved ``offset`` down and up (camera y, turned back like the sideways ones)."""
    T = np.asarray(T, np.float64)
    ang = math.atan2(offset, radius)
    t = math.radians(turn_deg)
    xis = [(offset, 0, 0, 0, -ang, 0), (-offset, 0, 0, 0, ang, 0), (0, 0, offset, 0, 0, 0), (0, 0, -offset, 0, 0, 0),
           (0, 0, 0, 0, t, 0), (0, 0, 0, 0, -t, 0), (0, offset, 0, ang, 0, 0), (0, -offset, 0, -ang, 0, 0)]
    return [T @ se3.se3_exp(np.array(x, np.float64)) for x in xis]
