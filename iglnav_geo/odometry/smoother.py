"""A batch smoother over the per-frame poses of a tracked trajectory: each frame's registration is a measurement
with its own information matrix, and the camera moves smoothly (a constant-velocity model whose accelerations are
penalised, robustly). Registration of a frame against depth leaves one direction weak: a rotation about the camera
and a sideways shift that mimics it on a surface ahead (a pivot ~1 m in front); per frame its error lies mostly
there, and the trajectory jitters along it. The smoothness of the camera centre decides that direction, the data
the strong ones; a real rotation burst passes (Huber kernel on the accelerations), and the smoother looks at the
frames on both sides, so it does not feed back into tracking as a causal motion prior does.

Unknowns: per frame a rotation ``omega`` (right perturbation, camera frame) and a centre shift ``u`` (world), around
the current estimate; Gauss-Newton with iteratively re-weighted (Huber) accelerations, on a sparse system of
``6 N`` unknowns.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError


@dataclass
class SmoothConfig(ConfigBase):
    """Sigmas are per frame (the constant-velocity model counts frames: see docs/tuning.md, SLAM timing)."""

    enabled: bool = True
    sigma_acc_m: float = 0.0005         # change of the camera centre's step from one frame to the next, metres
    sigma_acc_rad: float = 0.01         # change of the rotation step from one frame to the next, radians
    huber: float = 3.0                  # accelerations beyond this many sigmas count linearly (a real burst)
    data_sigma_m: float = 0.003         # the registration's uncertainty: its point-to-point information per
    #                                     point scaled by 1 / data_sigma_m^2 (point_information)
    fallback_sigma_m: float = 0.01      # a frame without an information matrix (no map refinement): metres ...
    fallback_sigma_rad: float = 0.01    # ... and radians per axis
    iterations: int = 4                 # Gauss-Newton / re-weighting rounds

    def validate(self) -> "SmoothConfig":
        for name in ("sigma_acc_m", "sigma_acc_rad", "huber", "data_sigma_m", "fallback_sigma_m",
                     "fallback_sigma_rad"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} {getattr(self, name)}", f"SmoothConfig.{name}", "a positive number")
        if self.iterations < 1:
            raise ConfigError(f"iterations {self.iterations}", "SmoothConfig.iterations", "at least 1")
        return self


def point_information(points: np.ndarray, sigma_m: float) -> Optional[np.ndarray]:
    """Information of a right perturbation ``(omega, v)`` of a camera pose from its ``(n, 3)`` camera-frame points
    registered point to point (rows ``[-[p]x, I]`` per point), normalised per point and scaled by
    ``1 / sigma_m^2`` (Open3D's odometry information matrix has the same rows, in the reference frame)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(p)
    if n == 0:
        return None
    S = p.T @ p / n                    # second moments
    m = p.mean(0)
    M = np.array([[0, -m[2], m[1]], [m[2], 0, -m[0]], [-m[1], m[0], 0]])
    H = np.zeros((6, 6))
    H[:3, :3] = np.trace(S) * np.eye(3) - S   # sum of [p]x^T [p]x / n
    H[:3, 3:] = M                      # sum of ([-[p]x])^T I / n = [m]x
    H[3:, :3] = M.T
    H[3:, 3:] = np.eye(3)
    return H / sigma_m ** 2


def _skew(w: np.ndarray) -> np.ndarray:
    z = np.zeros(len(w))
    return np.stack([np.stack([z, -w[:, 2], w[:, 1]], 1), np.stack([w[:, 2], z, -w[:, 0]], 1),
                     np.stack([-w[:, 1], w[:, 0], z], 1)], 1)


def _so3_exp(w: np.ndarray) -> np.ndarray:
    from iglnav_geo.geometry.se3 import so3_exp

    return so3_exp(w)


def _so3_log(R: np.ndarray) -> np.ndarray:
    from iglnav_geo.geometry.se3 import so3_log

    return so3_log(R)


def _data_blocks(R: np.ndarray, info: Sequence, cfg: SmoothConfig) -> np.ndarray:
    """Per frame the 6x6 information of ``(omega, u)`` (u: world centre shift = R v)."""
    N = len(R)
    fb = np.diag([cfg.fallback_sigma_rad ** -2] * 3 + [cfg.fallback_sigma_m ** -2] * 3)
    out = np.empty((N, 6, 6))
    for i in range(N):
        H = info[i] if i < len(info) else None
        if H is None:
            out[i] = fb
            continue
        M = np.eye(6)
        M[3:, 3:] = R[i].T  # v = R^T u
        out[i] = M.T @ H @ M
    return out


def _accel_rows(R: np.ndarray, c: np.ndarray, cfg: SmoothConfig, cuts: np.ndarray):
    """Residuals and sparse Jacobian blocks of the translation and rotation accelerations at frames 1..N-2 (not
    across a cut). Returns (kind, centre index i, residual (M, 3), blocks {offset -1/0/+1: (M, 3, 6)})."""
    N = len(R)
    i = np.arange(1, N - 1)
    i = i[~(cuts[i - 1] | cuts[i])]  # cuts[k]: no motion link between frames k and k+1
    D = np.swapaxes(R[:-1], 1, 2) @ R[1:]              # body-frame relative rotations, (N-1)
    r = _so3_log(D)
    rows = []
    # translation: c[i+1] - 2 c[i] + c[i-1]
    rt = (c[i + 1] - 2 * c[i] + c[i - 1]) / cfg.sigma_acc_m
    eye = np.zeros((len(i), 3, 6))
    eye[:, :, 3:] = np.eye(3) / cfg.sigma_acc_m
    rows.append((i, rt, {-1: eye, 0: -2 * eye, 1: eye}, cfg.sigma_acc_m))
    # rotation: log(D_i) - log(D_{i-1}), linearised: d log(D_i) = w_{i+1} - D_i^T w_i
    rr = (r[i] - r[i - 1]) / cfg.sigma_acc_rad
    s = 1.0 / cfg.sigma_acc_rad
    Jm = np.zeros((len(i), 3, 6))
    Jm[:, :, :3] = np.swapaxes(D[i - 1], 1, 2) * s          # from -(w_i - D_{i-1}^T w_{i-1})
    J0 = np.zeros((len(i), 3, 6))
    J0[:, :, :3] = (-np.swapaxes(D[i], 1, 2) - np.eye(3)) * s
    Jp = np.zeros((len(i), 3, 6))
    Jp[:, :, :3] = np.eye(3) * s
    rows.append((i, rr, {-1: Jm, 0: J0, 1: Jp}, cfg.sigma_acc_rad))
    return rows


def smooth_poses(poses: np.ndarray, info: Sequence, config: Optional[SmoothConfig] = None,
                 cuts: Optional[np.ndarray] = None) -> np.ndarray:
    """``poses (N, 4, 4)`` smoothed: ``info[i]`` the 6x6 information of frame i's right perturbation
    ``(omega, v)`` (None: ``fallback_sigma_*``), ``cuts[i]`` True where frames i and i+1 are not linked by
    motion (a relocalization jump). The first frame's pose is held."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    cfg = config or SmoothConfig()
    P = np.asarray(poses, np.float64)
    N = len(P)
    if N < 3:
        return P.copy()
    cuts = np.zeros(N - 1, bool) if cuts is None else np.asarray(cuts, bool)[:N - 1]
    R0, c0 = P[:, :3, :3].copy(), P[:, :3, 3].copy()
    R, c = R0.copy(), c0.copy()
    Hd = _data_blocks(R0, info, cfg)
    Hd[0] += np.eye(6) * 1e12  # the first frame is the world
    for _ in range(cfg.iterations):
        e = np.concatenate([_so3_log(np.swapaxes(R0, 1, 2) @ R), c - c0], 1)  # current offset from the data
        g = np.einsum("nij,nj->ni", Hd, e).reshape(-1)
        rows, cols, vals = [], [], []
        base = np.arange(N)[:, None, None] * 6
        rr = base + np.arange(6)[None, :, None]
        cc = base + np.arange(6)[None, None, :]
        rows.append(np.broadcast_to(rr, Hd.shape).ravel())
        cols.append(np.broadcast_to(cc, Hd.shape).ravel())
        vals.append(Hd.ravel())
        for i, res, J, sig in _accel_rows(R, c, cfg, cuts):
            nr = np.linalg.norm(res, axis=1)
            w = np.where(nr > cfg.huber, cfg.huber / np.maximum(nr, 1e-12), 1.0)
            for a in (-1, 0, 1):
                Ja = J[a] * np.sqrt(w)[:, None, None]
                np.add.at(g.reshape(N, 6), i + a, np.einsum("mki,mk->mi", Ja, res * np.sqrt(w)[:, None]))
                for b in (-1, 0, 1):
                    Jb = J[b] * np.sqrt(w)[:, None, None]
                    blk = np.einsum("mki,mkj->mij", Ja, Jb)
                    rows.append(((i + a)[:, None, None] * 6 + np.arange(6)[None, :, None]
                                 + 0 * np.arange(6)[None, None, :]).ravel())
                    cols.append(((i + b)[:, None, None] * 6 + np.arange(6)[None, None, :]
                                 + 0 * np.arange(6)[None, :, None]).ravel())
                    vals.append(blk.ravel())
        A = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(6 * N, 6 * N))
        x = spsolve(A, -g).reshape(N, 6)
        if not np.all(np.isfinite(x)):
            break
        R = R @ _so3_exp(x[:, :3])
        c = c + x[:, 3:]
        if np.abs(x).max() < 1e-7:
            break
    out = P.copy()
    out[:, :3, :3] = R
    out[:, :3, 3] = c
    return out
