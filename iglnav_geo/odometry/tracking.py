"""Tracking against the project's own Gaussian map (frame-to-model, as KinectFusion / ElasticFusion): render depth
and colour from the map at the predicted pose with :func:`iglnav_geo.render.rasterize`, then refine the pose with
Open3D's multi-scale RGB-D odometry of the frame against that render (the "hybrid" term: point-to-plane ICP plus a
photometric term, coarse to fine over an image pyramid).

And :class:`KeyframeAnchors`: every Gaussian remembers the keyframe it was first seen from, so that after a pose
graph optimisation the map follows the corrected keyframe poses (a wrapper around :class:`GaussianMap`'s public
re-anchoring API: ``live_slots(first_seen=)`` after each integration, ``transform_slots`` after an optimisation, which
re-inserts moved Gaussians through the map's own remove / insert, so voxel hash, embedding and budget stay
consistent).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.geometry.camera import Camera


@dataclass
class TrackConfig(ConfigBase):
    """Refinement of a frame's predicted pose against a render of the map (point-to-plane ICP plus a photometric
    term, coarse to fine). The small image samples the frame's pixels 0, stride, 2 stride, .. exactly (colour
    blurred first), with the intrinsics divided by the stride: a centre-aligned resize against a nearest-pixel
    depth would misplace one by 3/8 of a small pixel, a rotation bias that accumulates. A shared render (see
    ``render_every``) is the reference of a frame-to-model registration from wherever it was rendered: the
    odometry starts at the render-to-prediction motion."""

    stride: int = 2                     # render and match every stride-th pixel of the frame (pixels)
    iterations: tuple = (4, 3, 2)       # iterations per pyramid level, coarse to fine
    depth_max: float = 4.0              # depth beyond this is ignored, metres
    depth_outlier_trunc: float = 0.05   # correspondences further apart than this are dropped, metres
    depth_huber_delta: float = 0.03     # Huber threshold of the depth residual, metres
    intensity_huber_delta: float = 0.1  # Huber threshold of the intensity residual (intensity in [0, 1])
    method: str = "hybrid"              # "hybrid" (point-to-plane + photometric), "intensity", "point_to_plane"
    min_alpha: float = 0.6              # rendered pixels less covered than this are holes (no depth, no colour)
    min_coverage: float = 0.3           # fraction of the render that must be covered to track against it at all
    min_fitness: float = 0.3            # refinement rejected (the prediction kept) below this fitness
    max_correction_m: float = 0.08      # ... or when it moves the prediction by more than this, metres
    max_correction_rad: float = 0.12    # ... or this, radians
    render_every: int = 6               # frames that may share one map render (1: render at every frame); redone
    #                                     when the map changed and this many frames passed
    render_min_coverage: float = 0.6    # ... or when the frame's prediction sees less than this fraction of the
    #                                     render (the render's covered fraction is the proxy)
    motion_sigma_trans: float = 0.0     # constant-velocity motion prior on the refined pose: metres per frame per
    #                                     axis (0: no prior; 0.003 with data_sigma_m 0.002 is the measured option,
    #                                     see fuse_motion_prior)
    motion_sigma_rot: float = 0.02      # ... radians per frame per axis
    data_sigma_m: float = 0.003         # the registration's own uncertainty against which the prior is weighed:
    #                                     metres per axis where the geometry constrains the pose (its information
    #                                     matrix, per correspondence, is scaled by 1 / data_sigma_m^2)


class MapTracker:
    """``refine(gaussians, rgb, depth, T_pred) -> (T, info)``: the frame's pose refined against the map render."""

    def __init__(self, camera: Camera, config: Optional[TrackConfig] = None):
        import open3d as o3d

        self.config = config or TrackConfig()
        c = self.config
        self._o3d = o3d
        st = self.stride = max(1, int(c.stride))
        self.camera = Camera(-(-camera.width // st), -(-camera.height // st), camera.fx / st, camera.fy / st,
                             camera.cx / st, camera.cy / st)
        odo = o3d.t.pipelines.odometry
        self._K = o3d.core.Tensor(self.camera.K, dtype=o3d.core.Dtype.Float64)
        self._method = {"hybrid": odo.Method.Hybrid, "intensity": odo.Method.Intensity,
                        "point_to_plane": odo.Method.PointToPlane}[c.method]
        self._criteria = [odo.OdometryConvergenceCriteria(int(i)) for i in c.iterations]
        self._params = odo.OdometryLossParams(c.depth_outlier_trunc, c.depth_huber_delta, c.intensity_huber_delta)

    def small(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame at the tracking resolution: every ``stride``-th pixel, colour low-passed first (no aliasing),
        depth as measured (no mixed depths at edges)."""
        import cv2

        st = self.stride
        if st == 1:
            return rgb, depth
        return cv2.GaussianBlur(rgb, (0, 0), st / 2.0)[::st, ::st], depth[::st, ::st]

    def render(self, gaussians, T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Colour ``(h, w, 3)`` float32 in [0, 1], depth ``(h, w)`` float32 (0: hole) and the covered fraction."""
        import torch

        from iglnav_geo.render import rasterize

        with torch.no_grad():
            rgb, depth, alpha, _ = rasterize(gaussians, self.camera, T_world_cam)
        a = alpha.numpy()
        ok = a >= self.config.min_alpha
        col = np.where(ok[..., None], rgb.numpy() / np.maximum(a, 1e-6)[..., None], 0.0).clip(0, 1)
        d = np.where(ok, depth.numpy(), 0.0)
        return col.astype(np.float32), d.astype(np.float32), float(ok.mean())

    def reference(self, gaussians, T_world_cam: np.ndarray) -> dict:
        """A map render to register frames against: ``{"T", "rgbd" (Open3D), "coverage"}``."""
        o3d = self._o3d
        r_col, r_d, cover = self.render(gaussians, T_world_cam)
        tgt = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(np.ascontiguousarray(r_col)),
                                       o3d.t.geometry.Image(np.ascontiguousarray(r_d)))
        return {"T": np.asarray(T_world_cam, np.float64).copy(), "rgbd": tgt, "coverage": cover}

    def refine(self, gaussians, rgb: np.ndarray, depth: np.ndarray, T_pred: np.ndarray,
               ref: Optional[dict] = None, T_motion: Optional[np.ndarray] = None) -> tuple[np.ndarray, dict]:
        """Pose of the frame (``rgb`` uint8, ``depth`` metres at any resolution) refined from ``T_pred`` against
        the map rendered at ``T_pred`` (or against ``ref``, a :meth:`reference` rendered elsewhere);
        ``info["accepted"]`` says whether the refinement was kept. ``T_motion``: the constant-velocity
        prediction ``T_world_cam``, fused as a prior when ``motion_sigma_trans`` > 0 (:func:`fuse_motion_prior`)."""
        from iglnav_geo.geometry.se3 import rotation_angle

        o3d = self._o3d
        c = self.config
        if ref is None:
            ref = self.reference(gaussians, T_pred)
        cover = ref["coverage"]
        info = {"coverage": cover, "accepted": False}
        if cover < c.min_coverage:
            info["reason"] = "map_not_covering"
            return T_pred, info
        s_rgb, s_d = self.small(rgb, depth)
        src = o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(np.ascontiguousarray(s_rgb.astype(np.float32) / 255.0)),
                                       o3d.t.geometry.Image(np.ascontiguousarray(s_d.astype(np.float32))))
        init = np.linalg.inv(ref["T"]) @ np.asarray(T_pred, np.float64)  # T_ref_pred
        try:
            res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
                src, ref["rgbd"], self._K, o3d.core.Tensor(init), 1.0, c.depth_max, self._criteria, self._method,
                self._params)
        except RuntimeError:  # a pyramid level without valid correspondences
            info["reason"] = "no_correspondence"
            return T_pred, info
        T_rc = res.transformation.numpy().astype(np.float64)  # T_ref_cur
        if T_motion is not None and c.motion_sigma_trans > 0 and np.all(np.isfinite(T_rc)):
            H = o3d.t.pipelines.odometry.compute_odometry_information_matrix(
                src.depth, ref["rgbd"].depth, self._K, o3d.core.Tensor(T_rc), c.depth_outlier_trunc, 1.0,
                c.depth_max).numpy().astype(np.float64)
            T_rc = fuse_motion_prior(T_rc, np.linalg.inv(ref["T"]) @ np.asarray(T_motion, np.float64), H, c)
        D = np.linalg.inv(init) @ T_rc  # T_pred_cur
        fit = float(res.fitness)
        info.update(fitness=fit, inlier_rmse=float(res.inlier_rmse),
                    correction_m=float(np.linalg.norm(D[:3, 3])), correction_rad=float(rotation_angle(D[:3, :3])))
        if not np.all(np.isfinite(D)) or fit < c.min_fitness:
            info["reason"] = "low_fitness"
            return T_pred, info
        if info["correction_m"] > c.max_correction_m or info["correction_rad"] > c.max_correction_rad:
            info["reason"] = "correction_too_large"
            return T_pred, info
        info["accepted"] = True
        return T_pred @ D, info


def fuse_motion_prior(T: np.ndarray, T_prior: np.ndarray, info: np.ndarray, config: TrackConfig) -> np.ndarray:
    """The registered pose ``T`` moved towards the motion prior ``T_prior`` (both ``T_ref_cur``) by the Laplace
    approximation of adding the prior to the registration's cost: ``T' = exp(a) T`` with
    ``a = (H + L)^-1 L log(T_prior T^-1)``, ``H`` Open3D's information matrix of the registration (rotation
    first, left perturbation in the reference frame, one unit per correspondence in the translation block)
    normalised per correspondence and scaled by ``1 / data_sigma_m^2``, ``L`` the prior's diagonal information.
    Where the geometry leaves a direction weak (a rotation that a sideways shift nearly mimics on a distant
    wall) the prior decides it; where it is strong the data does."""
    from iglnav_geo.geometry.se3 import se3_exp, se3_log

    n = float(info[3, 3])
    if not n > 0 or not config.data_sigma_m > 0 or not np.all(np.isfinite(info)):
        return T  # no correspondences, or data taken as exact
    order = [3, 4, 5, 0, 1, 2]  # Open3D's (rotation, translation) -> se3's (rho, phi)
    H = info[np.ix_(order, order)] / (n * config.data_sigma_m ** 2)
    L = np.diag([config.motion_sigma_trans ** -2] * 3 + [config.motion_sigma_rot ** -2] * 3)
    d = se3_log(np.asarray(T_prior, np.float64) @ np.linalg.inv(T))
    a = np.linalg.solve(H + L, L @ d)
    return se3_exp(a) @ T


class KeyframeAnchors:
    """Per-slot keyframe ids for a :class:`GaussianMap`; ``after_integrate(kf)`` labels the Gaussians the last
    integration created, ``reanchor(deltas)`` moves every Gaussian by its keyframe's world correction. Through the
    map's public re-anchoring API only (``slot_count``, ``live_slots``, ``transform_slots``)."""

    def __init__(self, gmap):
        self.gmap = gmap
        self.kf = np.full(0, -1, np.int32)

    def _grow(self) -> None:
        n = self.gmap.slot_count
        if len(self.kf) < n:
            self.kf = np.concatenate([self.kf, np.full(max(n - len(self.kf), len(self.kf)), -1, np.int32)])

    def after_integrate(self, kf_id: int) -> None:
        g = self.gmap
        self._grow()
        # slots created by this integration (new, or re-used from the free list)
        self.kf[g.live_slots(first_seen=g.frames - 1)] = kf_id

    def reanchor(self, deltas: np.ndarray, min_move_m: float = 1e-4, min_move_rad: float = 1e-5) -> int:
        """Apply ``deltas[k]`` ((K, 4, 4) world corrections ``T_new T_old^-1``) to the Gaussians of keyframe ``k``.
        Returns how many Gaussians moved."""
        from iglnav_geo.geometry.se3 import rotation_angle

        g = self.gmap
        self._grow()
        deltas = np.asarray(deltas, np.float64)
        moving_kf = (np.linalg.norm(deltas[:, :3, 3], axis=1) > min_move_m) | \
                    (rotation_angle(deltas[:, :3, :3]) > min_move_rad)
        live = g.live_slots()
        k = self.kf[live]
        sel = (k >= 0) & (k < len(deltas))
        sel[sel] &= moving_kf[k[sel]]
        s, k = live[sel], k[sel]
        if len(s) == 0:
            return 0
        after = g.transform_slots(s, deltas[k])
        self._grow()
        ok = after >= 0
        self.kf[after[ok]] = k[ok]  # the re-inserted Gaussians keep their keyframe
        return int(len(s))
