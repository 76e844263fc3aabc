"""Camera pose from 2D-3D pairs (perspective-n-point): the project's one PnP function, :func:`solve_pnp`.

Two solvers behind one call:
  - ``"colmap"``: pycolmap's LO-RANSAC absolute pose + non-linear refinement; optionally a SIMPLE_PINHOLE camera
    whose focal length is estimated and refined (a goal photo without intrinsics). The fine stage uses it.
  - ``"epnp"``: OpenCV EPnP in RANSAC, then (``refine``) a Levenberg-Marquardt refinement on the inliers; the camera
    is fixed. Loop closure (:mod:`iglnav_geo.odometry.loops`) and the navigator's camera-image PnP use it.
Both return the pose as ``T_world_cam`` (4x4 camera-to-world, OpenCV camera axes) of the points' frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry import se3
from iglnav_geo.geometry.camera import Camera

SOLVERS = ("colmap", "epnp")


@dataclass
class PnPResult:
    """A PnP solution: ``T_world_cam`` (4, 4), the camera (the input one, or with the refined focal length) and
    the inlier mask over the input pairs (N,) bool."""

    T_world_cam: np.ndarray
    camera: Camera
    inliers: np.ndarray

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def solve_pnp(uv: np.ndarray, X_world: np.ndarray, camera: Camera, max_error_px: float, *, solver: str = "colmap",
              refine_focal: bool = False, seed: int = 0, iterations: int = 1000, confidence: float = 0.999,
              refine: bool = True) -> Optional[PnPResult]:
    """Pose of ``camera`` from pixels ``uv`` (N, 2) of points ``X_world`` (N, 3): RANSAC with the inlier gate
    ``max_error_px`` (reprojection error, pixels), then a refinement on the inliers. None when the solver finds
    no pose (or, ``"colmap"``, fewer than 6 pairs or a non-finite focal length).

    ``solver="colmap"``: ``refine_focal`` estimates and refines one focal length; ``seed`` seeds its RANSAC.
    ``solver="epnp"``: ``iterations`` RANSAC iterations at ``confidence``; ``refine`` the LM step on the inliers.
    """
    if solver == "colmap":
        return _colmap(uv, X_world, camera, max_error_px, refine_focal, seed)
    if solver == "epnp":
        if refine_focal:
            raise ConfigError("refine_focal with the epnp solver", "solve_pnp", "solver='colmap' to refine the focal")
        return _epnp(uv, X_world, camera, max_error_px, iterations, confidence, refine)
    raise ConfigError(f"unknown PnP solver '{solver}'", "solve_pnp", f"one of {', '.join(SOLVERS)}")


def absolute_pose(uv: np.ndarray, X_world: np.ndarray, camera: Camera, max_error_px: float, refine_focal: bool,
                  seed: int = 0):
    """:func:`solve_pnp` with pycolmap as a tuple: ``(T_world_cam, camera, inlier mask)`` or None."""
    r = solve_pnp(uv, X_world, camera, max_error_px, solver="colmap", refine_focal=refine_focal, seed=seed)
    return None if r is None else (r.T_world_cam, r.camera, r.inliers)


def reprojection_px(T: np.ndarray, camera: Camera, uv: np.ndarray, X_world: np.ndarray) -> np.ndarray:
    """Reprojection error (pixels) of each point ``X_world`` (N, 3) against ``uv`` (N, 2) at pose ``T``
    (camera-to-world); infinite for points behind the camera."""
    pc = (X_world - T[:3, 3]) @ T[:3, :3]
    pix, z = camera.project(pc)
    err = np.linalg.norm(pix - uv, axis=1)
    return np.where(z > 0, err, np.inf)


def _colmap(uv, X_world, camera: Camera, max_error_px: float, refine_focal: bool, seed: int) -> Optional[PnPResult]:
    import pycolmap

    if len(uv) < 6:
        return None
    if refine_focal:
        cam = pycolmap.Camera(model="SIMPLE_PINHOLE", width=camera.width, height=camera.height,
                              params=[0.5 * (camera.fx + camera.fy), camera.cx, camera.cy])
    else:
        cam = pycolmap.Camera(model="PINHOLE", width=camera.width, height=camera.height,
                              params=[camera.fx, camera.fy, camera.cx, camera.cy])
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.estimate_focal_length = bool(refine_focal)
    est.ransac.max_error = float(max_error_px)
    est.ransac.random_seed = int(seed)
    ref = pycolmap.AbsolutePoseRefinementOptions()
    ref.refine_focal_length = bool(refine_focal)
    out = pycolmap.estimate_and_refine_absolute_pose(np.asarray(uv, np.float64), np.asarray(X_world, np.float64),
                                                     cam, est, ref)
    if out is None:
        return None
    T = se3.inverse(np.vstack([np.asarray(out["cam_from_world"].matrix(), np.float64).reshape(3, 4), [0, 0, 0, 1]]))
    if refine_focal:
        f, cx, cy = (float(v) for v in cam.params)
        if not (f > 0 and math.isfinite(f)):
            return None
        camera = Camera(camera.width, camera.height, f, f, cx, cy)
    return PnPResult(T, camera, np.asarray(out["inlier_mask"], bool))


def _epnp(uv, X_world, camera: Camera, max_error_px: float, iterations: int, confidence: float,
          refine: bool) -> Optional[PnPResult]:
    import cv2

    obj = np.asarray(X_world, np.float64)
    img = np.asarray(uv, np.float64)
    K = np.asarray(camera.K, np.float64)
    ok, rvec, tvec, idx = cv2.solvePnPRansac(obj, img, K, None, iterationsCount=int(iterations),
                                             reprojectionError=float(max_error_px), confidence=float(confidence),
                                             flags=cv2.SOLVEPNP_EPNP)
    if not ok or idx is None:
        return None
    idx = idx.ravel()
    if refine and len(idx):
        rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R, tvec.ravel()
    mask = np.zeros(len(obj), bool)
    mask[idx] = True
    return PnPResult(np.linalg.inv(T_cw), camera, mask)
