"""RGB-D sensor: Open3D ``RaycastingScene`` colour + depth for any :class:`Camera` and pose.

``render_rgbd(scene, camera, T_world_cam) -> (rgb (H, W, 3) uint8, depth (H, W) float32 m)``: one ray per pixel
centre (OpenCV axes, rays with camera-frame z = 1, so the ray parameter of a hit *is* the depth). Colour comes from
the hit triangle: textures sampled bilinearly through the barycentric-interpolated UVs (wrapping), or vertex
colours interpolated barycentrically. Built-in scenes (no baked lighting) get a fixed, view-independent Lambert
shade so that walls of different orientation differ; scanned meshes keep their baked colours. Depth beyond
``max_depth`` (Habitat's default 10 m) or a miss is 0 (invalid), colour of a miss is black.

``render_depth_reference`` is the slow, obvious reference (Moller-Trumbore against every triangle in numpy) that
tests and ``iglnav bench sensor`` compare the fast path with.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from iglnav_geo.data.frame import RGBDFrame
from iglnav_geo.geometry.camera import Camera

LIGHT_DIR = np.array([0.35, 0.55, 0.76]) / np.linalg.norm([0.35, 0.55, 0.76])
MISS = 4294967295  # Open3D's invalid id


class _TextureAtlas:
    """All textures of a scene flattened into one array so sampling is a single gather (no per-material loop)."""

    def __init__(self, textures: list):
        self.sizes = np.array([[t.shape[0], t.shape[1]] for t in textures], dtype=np.int64)  # (T, 2) H, W
        flat = [np.ascontiguousarray(t[..., :3]).reshape(-1, 3) for t in textures]
        self.offsets = np.concatenate([[0], np.cumsum([len(f) for f in flat])[:-1]]).astype(np.int64)
        self.data = np.concatenate(flat, axis=0).astype(np.float32)  # (sum H*W, 3)

    def sample(self, mat: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Bilinear, wrapping. ``mat (K,)`` material ids, ``uv (K, 2)`` -> ``(K, 3)`` float32 0..255."""
        H = self.sizes[mat, 0]
        W = self.sizes[mat, 1]
        off = self.offsets[mat]
        x = uv[:, 0] * W - 0.5
        y = uv[:, 1] * H - 0.5
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = (x - x0).astype(np.float32)[:, None]
        fy = (y - y0).astype(np.float32)[:, None]
        x0 = x0.astype(np.int64) % W
        y0 = y0.astype(np.int64) % H
        x1 = (x0 + 1) % W
        y1 = (y0 + 1) % H
        d = self.data
        c00 = d[off + y0 * W + x0]
        c01 = d[off + y0 * W + x1]
        c10 = d[off + y1 * W + x0]
        c11 = d[off + y1 * W + x1]
        return (c00 * (1 - fx) + c01 * fx) * (1 - fy) + (c10 * (1 - fx) + c11 * fx) * fy


def _atlas(scene) -> Optional[_TextureAtlas]:
    if not scene.has_texture:
        return None
    a = getattr(scene, "_atlas", None)
    if a is None:
        a = _TextureAtlas(scene.textures)
        scene._atlas = a
    return a


def cast_camera_rays(scene, camera: Camera, T_world_cam: np.ndarray, rays_cam: Optional[np.ndarray] = None) -> dict:
    """Cast one ray per pixel; returns Open3D's result as numpy: t_hit (N,), primitive_ids (N,), primitive_uvs
    (N, 2), primitive_normals (N, 3). ``rays_cam (H*W, 3)`` float32 z = 1 may be given (cached by :class:`Sensor`)."""
    import open3d as o3d

    if rays_cam is None:
        rays_cam = camera.rays().reshape(-1, 3).astype(np.float32)
    T = np.asarray(T_world_cam, dtype=np.float64)
    rays = np.empty((len(rays_cam), 6), dtype=np.float32)
    rays[:, :3] = T[:3, 3]
    rays[:, 3:] = rays_cam @ T[:3, :3].T.astype(np.float32)
    out = scene.raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays))
    return {k: out[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs", "primitive_normals")}


def shade_hits(scene, prim: np.ndarray, bary_uv: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Colour ``(K, 3)`` float32 0..255 of hits on triangles ``prim (K,)`` at barycentric ``bary_uv (K, 2)``
    (Open3D's: point = (1-u-v) v0 + u v1 + v v2) with hit normals ``normals (K, 3)``."""
    b1 = bary_uv[:, 0:1].astype(np.float32)
    b2 = bary_uv[:, 1:2].astype(np.float32)
    b0 = 1.0 - b1 - b2
    atlas = _atlas(scene)
    if atlas is not None:
        tuv = scene.triangle_uvs[prim]  # (K, 3, 2)
        uv = b0 * tuv[:, 0] + b1 * tuv[:, 1] + b2 * tuv[:, 2]
        col = atlas.sample(scene.triangle_material[prim], uv.astype(np.float64))
    elif scene.vertex_colors is not None:
        tri = scene.triangles[prim]
        vc = scene.vertex_colors
        col = (b0 * vc[tri[:, 0]] + b1 * vc[tri[:, 1]] + b2 * vc[tri[:, 2]]) * 255.0
    else:
        col = np.full((len(prim), 3), 180.0, dtype=np.float32)
    if _shade_flag(scene):
        lam = np.abs(normals.astype(np.float32) @ LIGHT_DIR.astype(np.float32))
        col = col * (0.62 + 0.38 * lam)[:, None]
    return col


_KERNELS: dict = {}


def _kernels():
    """numba kernels (compiled on first use, cached on disk): one pass over the pixels doing UV interpolation,
    bilinear texture sampling or vertex-colour interpolation, shading and depth masking."""
    if _KERNELS:
        return _KERNELS
    import numba as nb

    @nb.njit(cache=True, fastmath=True)
    def tex_kernel(t, prim, buv, nrm, tri_uvs, tri_mat, data, sizes, offsets, shade, light, max_depth, rgb, depth):
        n = t.shape[0]
        for i in range(n):
            p = prim[i]
            if p == 4294967295:
                depth[i] = 0.0
                rgb[i, 0] = 0
                rgb[i, 1] = 0
                rgb[i, 2] = 0
                continue
            depth[i] = t[i] if t[i] <= max_depth else 0.0
            b1 = buv[i, 0]
            b2 = buv[i, 1]
            b0 = 1.0 - b1 - b2
            u = b0 * tri_uvs[p, 0, 0] + b1 * tri_uvs[p, 1, 0] + b2 * tri_uvs[p, 2, 0]
            v = b0 * tri_uvs[p, 0, 1] + b1 * tri_uvs[p, 1, 1] + b2 * tri_uvs[p, 2, 1]
            m = tri_mat[p]
            H = sizes[m, 0]
            W = sizes[m, 1]
            off = offsets[m]
            x = u * W - 0.5
            y = v * H - 0.5
            fx0 = np.floor(x)
            fy0 = np.floor(y)
            fx = x - fx0
            fy = y - fy0
            x0 = int(fx0) % W
            y0 = int(fy0) % H
            x1 = (x0 + 1) % W
            y1 = (y0 + 1) % H
            s = 1.0
            if shade:
                lam = abs(nrm[i, 0] * light[0] + nrm[i, 1] * light[1] + nrm[i, 2] * light[2])
                s = 0.62 + 0.38 * lam
            for c in range(3):
                val = ((data[off + y0 * W + x0, c] * (1 - fx) + data[off + y0 * W + x1, c] * fx) * (1 - fy)
                       + (data[off + y1 * W + x0, c] * (1 - fx) + data[off + y1 * W + x1, c] * fx) * fy) * s
                rgb[i, c] = min(255.0, max(0.0, val + 0.5))

    @nb.njit(cache=True, fastmath=True)
    def vc_kernel(t, prim, buv, nrm, tris, vc, shade, light, max_depth, rgb, depth):
        n = t.shape[0]
        for i in range(n):
            p = prim[i]
            if p == 4294967295:
                depth[i] = 0.0
                rgb[i, 0] = 0
                rgb[i, 1] = 0
                rgb[i, 2] = 0
                continue
            depth[i] = t[i] if t[i] <= max_depth else 0.0
            b1 = buv[i, 0]
            b2 = buv[i, 1]
            b0 = 1.0 - b1 - b2
            s = 255.0
            if shade:
                lam = abs(nrm[i, 0] * light[0] + nrm[i, 1] * light[1] + nrm[i, 2] * light[2])
                s = 255.0 * (0.62 + 0.38 * lam)
            a, b, cc = tris[p, 0], tris[p, 1], tris[p, 2]
            for c in range(3):
                val = (b0 * vc[a, c] + b1 * vc[b, c] + b2 * vc[cc, c]) * s
                rgb[i, c] = min(255.0, max(0.0, val + 0.5))

    _KERNELS["tex"] = tex_kernel
    _KERNELS["vc"] = vc_kernel
    return _KERNELS


def _shade_flag(scene) -> bool:
    shade = scene.meta.get("shade")
    if shade is None:
        shade = scene.meta.get("source") == "builtin" or (not scene.has_texture and scene.vertex_colors is None)
    return bool(shade)


def render_rgbd(scene, camera: Camera, T_world_cam: np.ndarray, max_depth: float = 10.0,
                rays_cam: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """Render ``scene`` from ``T_world_cam`` (4x4 camera-to-world, OpenCV axes) with ``camera``.

    Returns ``rgb (H, W, 3) uint8`` and ``depth (H, W) float32`` metres (z-depth; 0 = miss or beyond ``max_depth``).
    """
    hits = cast_camera_rays(scene, camera, T_world_cam, rays_cam)
    n = len(hits["t_hit"])
    rgb = np.empty((n, 3), dtype=np.uint8)
    depth = np.empty(n, dtype=np.float32)
    k = _kernels()
    light = LIGHT_DIR.astype(np.float32)
    shade = _shade_flag(scene)
    if scene.has_texture:
        a = _atlas(scene)
        if getattr(scene, "_tri_uvs32", None) is None:
            scene._tri_uvs32 = np.ascontiguousarray(scene.triangle_uvs, dtype=np.float32)
        k["tex"](hits["t_hit"], hits["primitive_ids"], hits["primitive_uvs"], hits["primitive_normals"],
                 scene._tri_uvs32, scene.triangle_material, a.data, a.sizes, a.offsets, shade, light,
                 np.float32(max_depth), rgb, depth)
    elif scene.vertex_colors is not None:
        k["vc"](hits["t_hit"], hits["primitive_ids"], hits["primitive_uvs"], hits["primitive_normals"],
                scene.triangles, scene.vertex_colors, shade, light, np.float32(max_depth), rgb, depth)
    else:
        vc = np.full((len(scene.vertices), 3), 180.0 / 255.0, dtype=np.float32)
        k["vc"](hits["t_hit"], hits["primitive_ids"], hits["primitive_uvs"], hits["primitive_normals"],
                scene.triangles, vc, shade, light, np.float32(max_depth), rgb, depth)
    return rgb.reshape(camera.height, camera.width, 3), depth.reshape(camera.height, camera.width)


def render_rgbd_numpy(scene, camera: Camera, T_world_cam: np.ndarray, max_depth: float = 10.0,
                      rays_cam: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """The same as :func:`render_rgbd` in plain numpy (the reference the numba kernels are tested against)."""
    hits = cast_camera_rays(scene, camera, T_world_cam, rays_cam)
    t = hits["t_hit"]
    prim = hits["primitive_ids"]
    hit = prim != MISS
    rgb = np.zeros((len(t), 3), dtype=np.uint8)
    idx = np.flatnonzero(hit)
    if len(idx):
        col = shade_hits(scene, prim[idx].astype(np.int64), hits["primitive_uvs"][idx], hits["primitive_normals"][idx])
        rgb[idx] = np.clip(col + 0.5, 0, 255).astype(np.uint8)
    depth = np.where(hit & (t <= max_depth), t, 0.0).astype(np.float32)
    return rgb.reshape(camera.height, camera.width, 3), depth.reshape(camera.height, camera.width)


class Sensor:
    """An RGB-D camera bound to a scene: caches the pixel rays of its :class:`Camera`."""

    def __init__(self, scene, camera: Camera, max_depth: float = 10.0):
        self.scene = scene
        self.camera = camera
        self.max_depth = float(max_depth)
        self._rays = camera.rays().reshape(-1, 3).astype(np.float32)

    def render(self, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return render_rgbd(self.scene, self.camera, T_world_cam, self.max_depth, self._rays)

    def frame(self, T_world_cam: np.ndarray, index: int = 0, timestamp: float = 0.0) -> RGBDFrame:
        rgb, depth = self.render(T_world_cam)
        return RGBDFrame(rgb=rgb, depth=depth, camera=self.camera, T_world_cam=np.array(T_world_cam, dtype=np.float64),
                         timestamp=timestamp, index=index, meta={"source": f"sim:{self.scene.name}"})


def render_frame(scene, camera: Camera, T_world_cam: np.ndarray, max_depth: float = 10.0, index: int = 0,
                 timestamp: float = 0.0) -> RGBDFrame:
    """:func:`render_rgbd` wrapped as an :class:`RGBDFrame` (pose attached)."""
    return Sensor(scene, camera, max_depth).frame(T_world_cam, index, timestamp)


def render_depth_reference(scene, camera: Camera, T_world_cam: np.ndarray, pixels: np.ndarray,
                           chunk: int = 4096) -> tuple[np.ndarray, np.ndarray]:
    """Slow reference: z-depth and hit triangle for ``pixels (K, 2)`` (u, v) by Moller-Trumbore against every
    triangle (numpy, no acceleration structure). Returns ``depth (K,)`` (inf on a miss) and ``tri (K,)`` (-1)."""
    T = np.asarray(T_world_cam, dtype=np.float64)
    uv = np.asarray(pixels, dtype=np.float64)
    d_cam = np.stack([(uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy,
                      np.ones(len(uv))], axis=1)
    D = d_cam @ T[:3, :3].T  # (K, 3)
    O = T[:3, 3]
    best = np.full(len(uv), np.inf)
    best_tri = np.full(len(uv), -1, dtype=np.int64)
    V = scene.vertices[scene.triangles]  # (M, 3, 3)
    for s in range(0, len(V), chunk):
        v0, e1, e2 = V[s:s + chunk, 0], V[s:s + chunk, 1] - V[s:s + chunk, 0], V[s:s + chunk, 2] - V[s:s + chunk, 0]
        p = np.cross(D[:, None, :], e2[None])  # (K, m, 3)
        det = np.einsum("mk,nmk->nm", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        tv = O - v0  # (m, 3)
        u = np.einsum("mk,nmk->nm", tv, p) * inv
        q = np.cross(tv, e1)  # (m, 3)
        v = np.einsum("nk,mk->nm", D, q) * inv
        t = np.einsum("mk,mk->m", e2, q)[None] * inv
        valid = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        t = np.where(valid, t, np.inf)
        j = np.argmin(t, axis=1)
        tj = t[np.arange(len(t)), j]
        better = tj < best
        best[better] = tj[better]
        best_tri[better] = j[better] + s
    return best, best_tri
