"""Coarse goal localization: the discrete 5-DoF search as one correlation over the scene grid (IGL-Nav Sec. 3.3).

Steps of :meth:`CoarseLocalizer.search`:
  1. scene: the map's pillar embedding (features, counts on a gravity-aligned grid) re-binned to the search voxel
     ``voxel`` (count-weighted means); each occupied voxel's ``[1, features]`` goes through f1 -> C' channels, and
     one more channel holds the occupancy;
  2. goal: the goal photo through the SAME Gaussian predictor as the map (same features), lifted to 3D points in
     the goal camera frame (centre at the origin). With depth: one point per predictor block, plus free-space
     samples along each ray in front of the surface (:func:`free_space`: none within ``free_margin`` voxels of a
     surface point: the last samples of a ray grazing a floor or wall lie in that surface's own voxel). Without
     depth: a frustum kernel, each pixel's feature spread along its ray over the depth prior ``depth_prior``
     (``depth_samples`` depths, weight 1/J each), no free space.
     Without intrinsics: one set of kernels per HFOV hypothesis (``hfov_hint`` if given, else
     ``hfov_hypotheses_deg``);
  3. orientations: the level-``level`` icosphere directions whose pitch lies in ``pitch_band_deg``; the goal points
     are rotated by the roll-free camera rotation of each direction and voxelized into kernels of one shared shape
     L x L x L (camera at the centre voxel); each occupied kernel voxel's ``[1, features]`` goes through f2, the
     free-space channel holds ``-free_weight``;
  4. correlation: activation ``A[n, x, y, z] = sum_c sum_o S[c, p + o - h] K[n, c, o] / |K_n|`` (h = L // 2,
     |K_n| kernel n's own surface weight: a perfect fit scores 1 in every direction; a frustum kernel's is its
     hypothesis' mean over directions), the camera at voxel p.
     Fast path: FFT (``torch.fft.rfftn``) over the padded grid, directions in chunks, the kernels' transforms
     cached for the next call while the padded grid shape is unchanged (padded to a multiple of
     ``pad_multiple``, so a growing map keeps its shape for a while).
     Reference: ``torch.nn.functional.conv3d`` (``method="direct"``). The pillar variant (``variant="pillar"``)
     folds height into channels and correlates in 2-D (FFT over x, y; reference ``conv2d``), one output per
     camera height. Default ``method="cascade"``: the FFT at twice the voxel over fewer directions proposes
     ``proposals`` cells, the exact sum is then evaluated only at their fine free voxels (:func:`score_at`),
     and ``climb_rounds`` times at the unscored neighbours of the best ``climb`` voxels;
     Options for thin, far, self-similar scenes (the simulator's apartments): ``scene_blur`` (empty voxels next
     to the surface get a fraction of their neighbours' f1 values: rounding one voxel off still counts),
     ``kernel_ball`` (goal points within L // 2 voxels only, so every direction keeps the same points),
     ``camera_z_band`` (candidate camera heights);
  5. output: the camera must be in a free voxel (and inside ``camera_z_band`` when given); top-k
     ``(x, y, z, pitch, yaw, score)`` after non-maximum suppression in the ground plane (``nms_radius``), and
     the BEV score map S_a (max over height and direction, on the embedding's grid, scaled to [0, 1]: 0 where no
     candidate is valid);
  6. verification (``verify`` > 0, default 48, goals with depth): the best ``verify`` NMS candidates are
     re-ranked without rendering at the map's own cell (0.1 m, not the search voxel): each goal point, placed by
     the candidate's pose, scores ``exp(-d^2 / 2 sigma^2)`` (d: distance to the nearest occupied map cell within
     ``verify_sigma``) times its colour histogram's agreement with that cell to the power
     ``verify_colour_power``; the best ``verify_refine`` of them first get a local (yaw, pitch) then (x, y, z)
     search (:func:`refine_poses`, two rounds): at the search's voxel and direction steps the truth scores far
     below its own exact pose. The refined poses are returned, ranked by this score (NMS again). The voxel
     score averages colour over 0.2 m and the floor plans repeat walls and floors, so look-alike places tie with
     the truth there; the colour at 0.1 m tells them apart.

  7. goals without depth, the map's Gaussians given (``search(..., gaussians=...)``, ``view.enabled``): the
     frustum kernel is not used (it scores near chance); the view search of
     :mod:`iglnav_geo.localize.coarse_verify` compares the photo with the map's colours seen from a lattice of
     free positions over sampled yaws and pitches, and returns its best poses and a BEV map of its scores.

Shapes: N directions (times hypotheses), C' = ``out_dim`` + 1 channels, grid X x Y x Z, kernel L^3.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional, Union

import numpy as np

from iglnav_geo.config import ConfigBase, validate_config
from iglnav_geo.errors import CameraError, ConfigError, DataError
from iglnav_geo.gaussians.types import Gaussians
from iglnav_geo.localize.coarse_verify import CoarseVerifyConfig, ViewVerifier
from iglnav_geo.localize.types import CoarseResult, GoalImage, PoseCandidate


@dataclass
class CoarseConfig(ConfigBase):
    """The coarse search's settings (the steps of the module docstring)."""

    level: int = 2                          # icosphere level g: 1, 2, 3, 4 give 42, 162, 642, 2562 directions
    pitch_band_deg: tuple = (-40.0, 40.0)   # keep directions with pitch in this band, degrees
    voxel: float = 0.2                      # edge of a search voxel (x, y and z), metres
    kernel_size: int = 27                   # L: kernels are L x L x L voxels, the camera at the centre
    variant: str = "voxel"                  # "voxel" (3-D correlation) | "pillar" (height folded into channels, 2-D)
    method: str = "cascade"                 # "cascade" | "fft" (exact, every voxel) | "direct" (conv3d reference)
    proposal_level: int = 2                 # cascade: icosphere level of the proposal pass (at twice the voxel)
    proposals: int = 96                     # cascade: coarse cells whose fine voxels get the exact score
    climb: int = 8                          # cascade: the best this many scored voxels get their 26 neighbours
    climb_rounds: int = 2                   # ... scored, this many rounds
    out_dim: int = 4                        # C', output channels of f1 and f2
    colour_weight: float = 1.0              # untrained projection: weight of the colour channels
    free_weight: float = 0.5                # untrained projection: penalty where the goal's free space is occupied
    top_k: int = 5                          # candidates returned after non-maximum suppression
    nms_radius: float = 0.5                 # non-maximum suppression radius in the ground plane, metres
    min_count: int = 1                      # map Gaussians a search voxel needs to count as occupied
    stride: int = 4                         # goal predictor block size, pixels
    free_samples: int = 3000                # rays sampled for the goal's free space
    free_band: float = 1.0                  # seen-free depth in front of the goal's surface, metres
    free_margin: float = 1.5                # free samples closer than this to a goal surface point are dropped,
    #                                         voxels (grazing rays on floors and walls)
    scene_blur: float = 0.0                 # fraction of the scene's f1 values spread to the 6 neighbours (0: none)
    camera_z_band: Optional[tuple] = None   # (LO, HI) heights the camera must lie in, aligned-frame metres (a
    #                                         protocol's goal heights above its floor); None: any free voxel
    kernel_ball: bool = False               # keep only goal points within L // 2 voxels of the camera (not the cube)
    depth_prior: tuple = (0.5, 3.5)         # (NEAR, FAR) depths of the frustum kernel of a goal without depth, metres
    depth_samples: int = 8                  # depths sampled over depth_prior per pixel
    hfov_hypotheses_deg: tuple = (50.0, 70.0, 90.0)  # horizontal fields of view tried for goals without
    #                                         intrinsics, degrees
    chunk: int = 32                         # directions per FFT batch
    pad_multiple: int = 16                  # FFT grid padded to a multiple of this (cached kernel transforms stay
    #                                         valid while a growing map keeps its padded shape), voxels
    cache_mb: float = 768.0                 # largest kernel-transform cache kept between calls, MiB
    predictor_weights: Optional[str] = None  # the map's Gaussian predictor: None (geometric base) / "default" / path
    verify: int = 48                        # re-rank this many NMS candidates at the map's fine cell (0: off)
    verify_sigma: float = 0.25              # falloff of a goal point's distance to the nearest occupied map cell
    #                                         (searched within this radius), metres
    verify_colour_power: float = 16.0       # the colour agreement (Bhattacharyya coefficient) to this power
    verify_refine: int = 5                  # the best this many verified candidates get a local pose search
    verify_points: int = 300                # goal points (merged at the map cell) used by the verification
    view: CoarseVerifyConfig = field(default_factory=CoarseVerifyConfig)  # goals without depth, given the map's
    #                                         Gaussians: the view search of coarse_verify instead of the frustum

    def validate(self) -> "CoarseConfig":
        lo, hi = (float(v) for v in self.pitch_band_deg)
        checks = [
            ("level", isinstance(self.level, (int, np.integer)) and 1 <= self.level <= 4, "an integer in 1..4"),
            ("pitch_band_deg", -90 <= lo <= hi <= 90, "LO <= HI within -90..90 degrees"),
            ("voxel", self.voxel > 0, "> 0 metres"),
            ("kernel_size", self.kernel_size >= 3 and self.kernel_size % 2 == 1, "an odd integer >= 3"),
            ("variant", self.variant in ("voxel", "pillar"), "voxel or pillar"),
            ("method", self.method in ("cascade", "fft", "direct"), "cascade, fft or direct"),
            ("proposal_level", 1 <= self.proposal_level <= 4, "an integer in 1..4"),
            ("proposals", self.proposals >= 1, ">= 1"),
            ("climb", self.climb >= 0, ">= 0 voxels"), ("climb_rounds", self.climb_rounds >= 0, ">= 0"),
            ("out_dim", self.out_dim >= 4, ">= 4"), ("top_k", self.top_k >= 1, ">= 1"),
            ("nms_radius", self.nms_radius >= 0, ">= 0 metres"), ("stride", self.stride >= 1, ">= 1"),
            ("depth_prior", 0 < self.depth_prior[0] <= self.depth_prior[1], "0 < NEAR <= FAR metres"),
            ("depth_samples", self.depth_samples >= 1, ">= 1"),
            ("hfov_hypotheses_deg", len(self.hfov_hypotheses_deg) > 0
             and all(0 < h < 180 for h in self.hfov_hypotheses_deg), "angles in (0, 180) degrees"),
            ("chunk", self.chunk >= 1, ">= 1"), ("free_band", self.free_band > 0, "> 0 metres"),
            ("pad_multiple", self.pad_multiple >= 1, ">= 1"),
            ("camera_z_band", self.camera_z_band is None or (len(self.camera_z_band) == 2
                               and float(self.camera_z_band[0]) <= float(self.camera_z_band[1])), "None or LO <= HI"),
            ("free_margin", self.free_margin >= 0, ">= 0 voxels"), ("scene_blur", 0 <= self.scene_blur <= 1, "in 0..1"),
            ("verify", self.verify >= 0, ">= 0 candidates"), ("verify_sigma", self.verify_sigma > 0, "> 0 metres"),
            ("verify_colour_power", self.verify_colour_power >= 0, ">= 0"),
            ("verify_refine", self.verify_refine >= 0, ">= 0 candidates"),
            ("verify_points", self.verify_points >= 1, ">= 1"),
        ]
        for name, ok, exp in checks:
            if not ok:
                raise ConfigError(f"coarse option {name} is {getattr(self, name)!r}", name, exp)
        return self


def search_directions(level: int, pitch_band_deg=(-40.0, 40.0)) -> np.ndarray:
    """``(N, 3)`` unit directions of the level-``level`` icosphere with pitch inside the band (aligned frame)."""
    from iglnav_geo.geometry.icosphere import icosphere

    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or not 1 <= level <= 4:
        raise ConfigError(f"icosphere level is {level!r}", "level", "an integer in 1..4")
    lo, hi = (math.radians(float(v)) for v in pitch_band_deg)
    V, _ = icosphere(int(level))
    pitch = np.arcsin(np.clip(V[:, 2], -1, 1))
    keep = (pitch >= lo - 1e-9) & (pitch <= hi + 1e-9)
    if not keep.any():
        raise ConfigError(f"pitch band {list(pitch_band_deg)} deg keeps no level-{level} direction",
                          "pitch_band_deg", "a band that holds at least one icosphere direction")
    return V[keep]


# ------------------------------------------------------------------------------------------------ the scene
def scene_grid(embedding: dict, voxel: float, min_count: int = 1) -> dict:
    """Re-bin the map embedding to the search voxel: occupancy ``(X, Y, Z)`` bool, count-weighted mean features
    ``(X, Y, Z, C)`` float32, ``origin (3,)`` (aligned corner of voxel 0), ``voxel``."""
    for k in ("features", "counts", "origin", "cell_size", "z_bin", "T_align"):
        if k not in embedding:
            raise DataError(f"embedding lacks '{k}'", "embedding", "the dict of GaussianMap.embedding()")
    counts = np.asarray(embedding["counts"])
    feats = np.asarray(embedding["features"], np.float32)
    C = feats.shape[-1] if feats.ndim == 4 else 0
    occ_idx = np.argwhere(counts > 0)
    if len(occ_idx) == 0:
        raise DataError("the map embedding is empty", "embedding", "a map with at least one Gaussian")
    step = np.array([embedding["cell_size"], embedding["cell_size"], embedding["z_bin"]], np.float64)
    origin = np.asarray(embedding["origin"], np.float64)
    centres = origin + (occ_idx + 0.5) * step
    lo = np.floor(centres.min(0) / voxel) * voxel
    vi = np.floor((centres - lo) / voxel).astype(np.int64)
    shape = tuple(int(v) for v in vi.max(0) + 1)
    w = counts[tuple(occ_idx.T)].astype(np.float64)
    flat = np.ravel_multi_index(tuple(vi.T), shape)
    n = int(np.prod(shape))
    cnt = np.bincount(flat, weights=w, minlength=n)
    f = np.zeros((n, C), np.float64)
    if C:
        fv = feats[tuple(occ_idx.T)].astype(np.float64) * w[:, None]
        for c in range(C):
            f[:, c] = np.bincount(flat, weights=fv[:, c], minlength=n)
        f[cnt > 0] /= cnt[cnt > 0, None]
    return {"occ": (cnt >= min_count).reshape(shape), "features": f.reshape(shape + (C,)).astype(np.float32),
            "origin": lo, "voxel": float(voxel), "feature_dim": C}


# ------------------------------------------------------------------------------------------------ the goal
def check_goal(goal: GoalImage) -> None:
    """Raise :class:`DataError` / :class:`CameraError` for an empty, malformed or mismatched goal."""
    rgb = goal.rgb
    if rgb is None or not isinstance(rgb, np.ndarray) or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0:
        shape = None if rgb is None else getattr(rgb, "shape", None)
        raise DataError(f"goal image has shape {shape}", f"goal '{goal.name}'", "an H x W x 3 colour image")
    H, W = rgb.shape[:2]
    if goal.depth is not None and tuple(np.shape(goal.depth)) != (H, W):
        raise DataError(f"goal depth is {tuple(np.shape(goal.depth))}, its image {(H, W)}", f"goal '{goal.name}'",
                        "a depth image of the colour image's size")
    if goal.camera is not None and (goal.camera.width, goal.camera.height) != (W, H):
        raise CameraError(f"goal camera is {goal.camera.width}x{goal.camera.height}, its image {W}x{H}",
                          f"goal '{goal.name}'", "a camera of the goal image's size")
    if goal.hfov_hint is not None and not 0 < goal.hfov_hint < math.pi:
        raise CameraError(f"goal hfov hint is {goal.hfov_hint!r} rad", f"goal '{goal.name}'", "in (0, pi)")


def goal_cameras(goal: GoalImage, hfov_hypotheses_deg) -> list:
    """The goal's camera hypotheses: its own camera, else one from its HFOV hint, else one per hypothesis (deg)."""
    from iglnav_geo.geometry.camera import Camera

    H, W = goal.rgb.shape[:2]
    if goal.camera is not None:
        return [goal.camera]
    if goal.hfov_hint is not None:
        return [Camera.from_hfov(W, H, float(goal.hfov_hint))]
    return [Camera.from_hfov(W, H, math.radians(h)) for h in hfov_hypotheses_deg]


def goal_hypotheses(goal: GoalImage, predictor, cfg: CoarseConfig) -> list[dict]:
    """The goal lifted to 3-D in its camera frame, one dict per camera hypothesis: ``points (M, 3)``,
    ``features (M, C)``, ``weights (M,)`` (1 with depth, 1/J on the frustum), ``free (F, 3)``, ``hfov`` (rad),
    ``kind`` ("depth" | "frustum")."""
    check_goal(goal)
    cams = goal_cameras(goal, cfg.hfov_hypotheses_deg)
    rgb = np.ascontiguousarray(goal.rgb, np.uint8)
    has_depth = goal.depth is not None and np.count_nonzero(np.asarray(goal.depth) > 0) > 0
    out = []
    for cam in cams:
        if has_depth:
            depth = np.nan_to_num(np.asarray(goal.depth, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            g = Gaussians(**predictor.predict_frame(rgb, depth, cam.K, np.eye(4)))
            P = np.asarray(g.means, np.float64)
            F = np.zeros((len(P), 0), np.float32) if g.features is None else np.asarray(g.features, np.float32)
            free = free_space(P, cfg)
            P, F, wts = _thin(P, F, np.ones(len(P)), 0.5 * cfg.voxel)
            out.append({"points": P, "features": F, "weights": np.minimum(wts, 1.0), "free": free, "hfov": cam.hfov,
                        "kind": "depth"})
        else:
            prior = float(np.sqrt(cfg.depth_prior[0] * cfg.depth_prior[1]))
            s = max(cfg.stride, 8)
            flat = np.full(rgb.shape[:2], prior, np.float32)
            g = Gaussians(**predictor.predict_frame(rgb, flat, cam.K, np.eye(4)))
            P0 = np.asarray(g.means, np.float64)
            F0 = np.zeros((len(P0), 0), np.float32) if g.features is None else np.asarray(g.features, np.float32)
            keep = np.arange(0, len(P0), max(1, (s // cfg.stride) ** 2))
            rays = P0[keep] / P0[keep, 2:3]
            ds = np.linspace(cfg.depth_prior[0], cfg.depth_prior[1], cfg.depth_samples)
            P = (rays[None] * ds[:, None, None]).reshape(-1, 3)
            F = np.tile(F0[keep], (len(ds), 1))
            P, F, wts = _thin(P, F, np.full(len(P), 1.0 / len(ds)), 0.5 * cfg.voxel)
            out.append({"points": P, "features": F, "weights": wts,
                        "free": np.zeros((0, 3)), "hfov": cam.hfov, "kind": "frustum"})
    return out


def free_space(P: np.ndarray, cfg: CoarseConfig, seed: int = 0) -> np.ndarray:
    """The free space a goal with depth has seen, from its surface points ``P (M, 3)`` (camera frame, centre at
    the origin): samples every half voxel along the rays of ``free_samples`` (seeded) points, from ``free_band``
    metres in front of the surface to one voxel before it, merged at half a voxel, none within ``free_margin``
    voxels of any surface point (a ray grazing a floor or wall ends in that surface's own voxel). ``(F, 3)``."""
    if len(P) == 0:
        return np.zeros((0, 3))
    r = np.linalg.norm(P, axis=1)
    rng = np.random.default_rng(seed)
    sel = rng.choice(len(P), size=min(len(P), cfg.free_samples), replace=False)
    step = 0.5 * cfg.voxel
    free = [P[i][None] / r[i] * np.arange(max(step, r[i] - cfg.free_band), r[i] - cfg.voxel, step)[:, None]
            for i in sel]
    free = _thin(np.concatenate(free), None, None, step)[0]
    if len(free) and cfg.free_margin > 0:
        from scipy.spatial import cKDTree

        dist, _ = cKDTree(P).query(free, distance_upper_bound=cfg.free_margin * cfg.voxel)
        free = free[~np.isfinite(dist)]
    return free


def kernel_voxels(hyp: dict, dirs: np.ndarray, voxel: float, L: int) -> dict:
    """The goal hypothesis rotated to every direction ``dirs (N, 3)`` and voxelized (numpy, sparse): ``rows``
    (flat indices into ``N * L^3`` of the occupied kernel voxels), their mean ``features (R, C)`` and surface
    ``strength (R,)`` (summed point weight, at most 1), ``free`` (flat indices of voxels the goal sees as empty),
    ``mass (N,)`` (each kernel's total strength). Voxel (i, j, k) of kernel n holds goal points at aligned offset
    ``((i, j, k) - L // 2) * voxel`` (rounded) from the camera, rotated by the roll-free rotation of ``dirs[n]``."""
    import scipy.sparse as sp

    from iglnav_geo.geometry.icosphere import rotation_from_direction

    h = L // 2
    R = rotation_from_direction(dirs)  # (N, 3, 3) aligned <- camera
    P, F, w, free = hyp["points"], hyp["features"], hyp["weights"], hyp["free"]
    # hyp["ball"] (config kernel_ball): keep the ball of radius h voxels around the camera only: a cube keeps
    # more of the goal along its diagonals, so the kernels of those directions hold more of it
    if hyp.get("ball", False):
        inside = np.linalg.norm(P, axis=1) <= h * voxel
        P, F, w = P[inside], F[inside], w[inside]
        if len(free):
            free = free[np.linalg.norm(free, axis=1) <= h * voxel]
    N = len(dirs)
    n_vox = L ** 3

    def flat_index(pts):
        q = (R.reshape(-1, 3).astype(np.float32) @ (pts.T.astype(np.float32) / voxel))  # (N * 3, M)
        q = q.reshape(N, 3, -1).transpose(0, 2, 1)  # (N, M, 3)
        idx = np.floor(q + 0.5).astype(np.int32) + h
        ok = np.all((idx >= 0) & (idx < L), axis=2)
        f = (idx[..., 0] * L + idx[..., 1]) * L + idx[..., 2] + np.arange(N, dtype=np.int64)[:, None] * n_vox
        return f, ok

    f, ok = flat_index(P)
    fi = f[ok]                                     # (nnz,) flat kernel voxel of each (direction, point) pair
    pi = np.broadcast_to(np.arange(len(P)), f.shape)[ok]
    wt = w[pi]
    rows, inv = np.unique(fi, return_inverse=True)
    M = sp.csr_matrix((wt, (inv.reshape(-1), pi)), shape=(len(rows), len(P)))
    occ_w = np.asarray(M.sum(1)).reshape(-1)
    feat = (M @ F.astype(np.float64)) / occ_w[:, None] if F.shape[1] else np.zeros((len(rows), 0))
    strength = np.minimum(occ_w, 1.0)
    free_rows = np.zeros(0, np.int64)
    if len(free):
        ff, okf = flat_index(free)
        free_rows = np.setdiff1d(np.unique(ff[okf]), rows, assume_unique=True)
    mass = np.bincount(rows // n_vox, weights=strength, minlength=N)
    return {"rows": rows, "features": feat.astype(np.float32), "strength": strength.astype(np.float32),
            "free": free_rows, "mass": np.maximum(mass, 1e-6), "N": N, "L": L}


def kernel_tensor(kv: dict, heads):
    """Dense kernels ``(N, C'+1, L, L, L)`` from :func:`kernel_voxels`: f2 of the occupied voxels times their
    strength, and ``-free_weight`` in the free-space channel. Differentiable in the heads' parameters."""
    import torch

    N, L = kv["N"], kv["L"]
    x = torch.from_numpy(np.concatenate([np.ones((len(kv["rows"]), 1), np.float32), kv["features"]], 1))
    y = heads.f2(x) * torch.from_numpy(kv["strength"])[:, None]
    Cp = y.shape[1]
    K = torch.zeros(N * L ** 3, Cp + 1, dtype=y.dtype)
    K = K.index_put((torch.from_numpy(kv["rows"]),), torch.cat([y, torch.zeros(len(y), 1)], 1))
    fr = torch.from_numpy(kv["free"])
    K = K.index_put((fr, torch.full_like(fr, Cp)), -heads.free_weight * torch.ones(len(fr)))
    return K.reshape(N, L, L, L, Cp + 1).permute(0, 4, 1, 2, 3).contiguous()


def _thin(P: np.ndarray, F: Optional[np.ndarray], w: Optional[np.ndarray], cell: float):
    """Merge points ``(M, 3)`` sharing a ``cell``-metre cube: mean position and (weighted) mean features,
    summed weights. Keeps the kernels' voxelization cheap without changing what lands in a search voxel."""
    if len(P) == 0:
        return P, F, w
    key = np.floor(P / cell).astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    n = len(cnt)
    Pm = np.stack([np.bincount(inv, P[:, k], n) for k in range(3)], 1) / cnt[:, None]
    if w is None:
        return Pm, None, None
    ws = np.bincount(inv, w, n)
    Fm = None
    if F is not None:
        Fm = np.stack([np.bincount(inv, w * F[:, k], n) for k in range(F.shape[1])], 1) / ws[:, None] \
            if F.shape[1] else np.zeros((n, 0), np.float32)
        Fm = Fm.astype(np.float32)
    return Pm, Fm, ws


def voxelize_kernels(hyp: dict, dirs: np.ndarray, voxel: float, L: int, heads):
    """Kernels ``(N, C'+1, L, L, L)`` for one hypothesis over directions ``dirs (N, 3)`` and their masses."""
    import torch

    kv = kernel_voxels(hyp, dirs, voxel, L)
    with torch.no_grad():
        return kernel_tensor(kv, heads), kv["mass"]


def scene_tensor(grid: dict, heads, blur: float = 0.0):
    """Scene channels ``(C'+1, X, Y, Z)``: f1 of occupied voxels (zero elsewhere) and the occupancy. ``blur`` > 0
    spreads the f1 channels (not the occupancy the free-space term reads) by the separable ``[blur, 1, blur]``
    filter along x, y and z into EMPTY voxels only: an empty voxel next to the surface gets ``blur`` times the
    weighted mean of its occupied neighbours, so a surface one voxel thick still meets a kernel surface that
    rounding put one voxel off (the camera's place inside its voxel and the direction step shift kernel voxels by
    up to one), at most ``blur`` of a hit, and a dense region is worth no more than a thin surface."""
    import torch

    occ = grid["occ"]
    idx = np.flatnonzero(occ)
    x = np.concatenate([np.ones((len(idx), 1), np.float32), grid["features"].reshape(-1, grid["feature_dim"])[idx]],
                       1)
    y = heads.f1(torch.from_numpy(x))
    Cp = y.shape[1]
    S = torch.zeros(occ.size, Cp + 1, dtype=y.dtype)
    S = S.index_put((torch.from_numpy(idx),), torch.cat([y, torch.ones(len(y), 1)], 1))
    S = S.reshape(occ.shape + (Cp + 1,)).permute(3, 0, 1, 2).contiguous()
    if blur > 0:
        def spread(F):
            for ax in (1, 2, 3):
                n = F.shape[ax]
                G = F.clone()
                if n > 1:
                    G.narrow(ax, 1, n - 1).add_(F.narrow(ax, 0, n - 1), alpha=blur)
                    G.narrow(ax, 0, n - 1).add_(F.narrow(ax, 1, n - 1), alpha=blur)
                F = G
            return F
        # an occupied voxel keeps its own value; an empty one gets ``blur`` times the weighted mean of its
        # occupied neighbours' (faces, edges, corners weighted blur, blur^2, blur^3): a near miss is worth at
        # most ``blur`` of a hit, however dense the region around it
        O = S[Cp:]
        so = spread(O)
        near = spread(S[:Cp]) / so.clamp(min=1e-6) * (so > 0)
        F = torch.where(O > 0, S[:Cp], blur * near)
        S = torch.cat([F, S[Cp:]], 0)
    return S


# ------------------------------------------------------------------------------------------------ correlation
def _pad_to(n: int, m: int) -> int:
    return int(math.ceil(n / m) * m)


def correlate_direct(S, K, variant: str = "voxel", z_out=None):
    """Reference: ``A[n, x, y, z] = sum_c sum_o S[c, p + o - h] K[n, c, o]`` with torch conv3d (voxel) or, per
    camera height ``z_out`` (default all), conv2d over x, y with height folded into channels (pillar).
    S ``(C, X, Y, Z)``, K ``(N, C, L, L, L)`` -> ``(N, X, Y, len(z_out))``."""
    import torch
    import torch.nn.functional as Fn

    L = K.shape[-1]
    h = L // 2
    Z = S.shape[-1]
    z_out = np.arange(Z) if z_out is None else np.asarray(z_out)
    if variant == "voxel":
        A = Fn.conv3d(S[None], K, padding=h)[0]
        return A[..., torch.from_numpy(z_out)]
    C = S.shape[0]
    Sp = Fn.pad(S, (h, h))  # pad z so every kernel plane has a scene plane
    P = Sp.permute(0, 3, 1, 2).reshape(1, C * (Z + 2 * h), S.shape[1], S.shape[2])  # height folded into channels
    outs = []
    for z in z_out:
        Kz = torch.zeros(K.shape[0], C, Z + 2 * h, L, L)
        Kz[:, :, z:z + L] = K.permute(0, 1, 4, 2, 3)
        outs.append(Fn.conv2d(P, Kz.reshape(K.shape[0], -1, L, L), padding=h)[0])
    return torch.stack(outs, -1)


class _FFTCorrelator:
    """FFT correlation with the kernels' transforms cached per padded shape."""

    def __init__(self, pad_multiple: int = 16, chunk: int = 32, cache_mb: float = 768.0):
        self.pad_multiple, self.chunk, self.cache_mb = pad_multiple, chunk, cache_mb
        self._key = None
        self._khat: list = []
        self.last_cached = False

    def __call__(self, S, K, kernel_key, variant: str = "voxel", z_out=None):
        import torch

        C, X, Y, Z = S.shape
        N, _, L = K.shape[:3]
        h = L // 2
        z_out = np.arange(Z) if z_out is None else np.asarray(z_out)
        m = self.pad_multiple
        if variant == "voxel":
            shape = (_pad_to(X + L - 1, m), _pad_to(Y + L - 1, m), _pad_to(Z + L - 1, 2))
            dims = (-3, -2, -1)
        else:
            shape = (_pad_to(X + L - 1, m), _pad_to(Y + L - 1, m))
            dims = (-2, -1)
        Sp = torch.zeros((C,) + shape if variant == "voxel" else (C, Z + 2 * h) + shape)
        if variant == "voxel":
            Sp[:, h:h + X, h:h + Y, h:h + Z] = S
        else:
            Sp[:, h:h + Z, h:h + X, h:h + Y] = S.permute(0, 3, 1, 2)
        Shat = torch.fft.rfftn(Sp, s=shape, dim=dims)
        key = (kernel_key, variant, shape, N)
        use_cache = kernel_key is not None and key == self._key
        self.last_cached = use_cache
        per_dir_mb = C * L * (np.prod(shape[:-1]) * (shape[-1] // 2 + 1)) * 8 / 2 ** 20 if variant == "pillar" else \
            C * np.prod(shape[:-1]) * (shape[-1] // 2 + 1) * 8 / 2 ** 20
        keep = kernel_key is not None and per_dir_mb * N <= self.cache_mb
        if not use_cache:
            self._khat, self._key = [], (key if keep else None)
        outs = []
        zt = torch.from_numpy(z_out)
        for ci, n0 in enumerate(range(0, N, self.chunk)):
            if use_cache:
                Khat = self._khat[ci]
            else:
                Kc = K[n0:n0 + self.chunk]
                if variant == "pillar":
                    Kc = Kc.permute(0, 1, 4, 2, 3)  # (n, C, Lz, L, L)
                Khat = torch.fft.rfftn(Kc, s=shape, dim=dims)
                if keep:
                    self._khat.append(Khat)
            if variant == "voxel":
                # sum over channels of Shat * conj(Khat): a multiply-add per channel (einsum's batched matmul
                # of (n x c) @ (c x 1) per frequency took twice the CPU time)
                Kc = Khat.conj()
                prod = Kc[:, 0] * Shat[0]
                for ch in range(1, C):
                    prod.addcmul_(Kc[:, ch], Shat[ch])
                A = torch.fft.irfftn(prod, s=shape, dim=dims)[:, :X, :Y][..., zt]
            else:
                # per camera height z: sum over channels c and kernel planes k of scene plane z + k
                Sz = torch.stack([Shat[:, z:z + L] for z in z_out], 0)  # (Zo, C, L, Fx, Fy)
                prod = torch.einsum("zckxy,nckxy->nzxy", Sz, Khat.conj())
                A = torch.fft.irfftn(prod, s=shape, dim=dims)[..., :X, :Y].permute(0, 2, 3, 1)
            outs.append(A)
        return torch.cat(outs, 0)


def sparse_kernels(K):
    """``K (N, C, L, L, L)`` as the sparse ``(N, D)`` matrix of its used columns and those columns' (channel,
    offset) pairs, for :func:`score_at`."""
    Kf = K.reshape(K.shape[0], -1)
    cols = (Kf != 0).any(0).nonzero().reshape(-1)
    return {"matrix": Kf[:, cols].to_sparse(), "cols": cols, "shape": tuple(K.shape)}


def score_at(S, K, positions, K_sparse: Optional[dict] = None):
    """Exact activation at given camera voxels only: ``A[n, m] = sum_c sum_o S[c, p_m + o - h] K[n, c, o]``.
    S ``(C, X, Y, Z)``, K ``(N, C, L, L, L)``, positions ``(M, 3)`` int voxel indices -> ``(N, M)``. The scene
    values under the kernels' used voxels around each position, times the sparse kernels (one sparse product)."""
    import torch
    import torch.nn.functional as Fn

    ks = sparse_kernels(K) if K_sparse is None else K_sparse
    C, X, Y, Z = S.shape
    L = ks["shape"][-1]
    h = L // 2
    Sp = Fn.pad(S, (h, h, h, h, h, h)).reshape(-1)
    Yp, Zp = Y + 2 * h, Z + 2 * h
    Vp = (X + 2 * h) * Yp * Zp
    cols = ks["cols"]
    c, o = cols // L ** 3, cols % L ** 3
    oi, oj, ok = o // (L * L), (o // L) % L, o % L
    col_off = c * Vp + (oi * Yp + oj) * Zp + ok  # (D,) flat offset of each used column from a patch corner
    pos = torch.as_tensor(np.asarray(positions, np.int64))
    base = (pos[:, 0] * Yp + pos[:, 1]) * Zp + pos[:, 2]
    P = Sp[col_off[:, None] + base[None, :]]  # (D, M)
    return torch.sparse.mm(ks["matrix"], P)  # (N, M)


_NEIGHBOURS = np.array([[i, j, k] for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                        if (i, j, k) != (0, 0, 0)])


# ------------------------------------------------------------------------------------------------ the localizer
class CoarseLocalizer:
    """The coarse 5-DoF search (see the module docstring). ``weights``: the f1/f2 heads, "default" (shipped,
    when present), None (untrained: geometry and colour) or a path. ``predictor``: the map's Gaussian predictor
    (default: loaded from ``config.predictor_weights``), so the goal gets the map's features.

    Methods: "fft" (the exact correlation over every voxel and direction, FFT), "direct" (the same with torch
    conv3d / conv2d: the reference), "cascade" (the default: an FFT pass at twice the voxel over the level-
    ``proposal_level`` directions proposes ``proposals`` coarse cells; the exact level-``level`` activation is
    then evaluated at the fine voxels inside them only, see :func:`score_at`)."""

    def __init__(self, config: Optional[CoarseConfig] = None, weights: Union[str, None] = "default",
                 predictor=None):
        self.config = validate_config(config or CoarseConfig(), "coarse options")
        self.weights = weights
        self._predictor = predictor
        self._heads = None
        self._fft = _FFTCorrelator(self.config.pad_multiple, self.config.chunk, self.config.cache_mb)
        self._kernel_cache: dict = {}
        self._scene_cache: dict = {}
        self._given_hyps = None
        self.dirs = search_directions(self.config.level, self.config.pitch_band_deg)
        self.proposal_dirs = search_directions(min(self.config.proposal_level, self.config.level),
                                               self.config.pitch_band_deg)
        self.viewer = ViewVerifier(self.config.view)

    @property
    def predictor(self):
        if self._predictor is None:
            from iglnav_geo.networks.gaussian_predictor import PredictorConfig, load_predictor

            self._predictor = load_predictor(self.config.predictor_weights, PredictorConfig(stride=self.config.stride))
        return self._predictor

    def heads(self, feature_dim: int):
        if self._heads is None or self._heads.hparams["feature_dim"] != feature_dim:
            from iglnav_geo.networks.coarse_heads import load_heads

            c = self.config
            self._heads = load_heads(self.weights, feature_dim, c.out_dim, c.colour_weight, c.free_weight)
        return self._heads

    def kernels(self, goal: GoalImage, feature_dim: int, dirs: Optional[np.ndarray] = None,
                voxel: Optional[float] = None, L: Optional[int] = None, tag: str = "main"):
        """``(K (N_total, C'+1, L, L, L), mass (N_total,), dir_index (N_total,), hyp_index, hyps)`` over all
        camera hypotheses, cached per goal object (and ``tag``)."""
        import torch

        c = self.config
        dirs = self.dirs if dirs is None else dirs
        voxel = c.voxel if voxel is None else voxel
        L = c.kernel_size if L is None else L
        key = (id(goal), goal.name, feature_dim, tag)
        hit = self._kernel_cache.get(tag)
        if hit is not None and hit[0] == key and hit[1] is goal:
            return hit[2]
        hyp_hit = self._kernel_cache.get("hyps")
        if hyp_hit is not None and hyp_hit[0] == key[:3] and hyp_hit[1] is goal:
            hyps = hyp_hit[2]
        else:
            hyps = self._given_hyps if self._given_hyps is not None else goal_hypotheses(goal, self.predictor, c)
            self._kernel_cache["hyps"] = (key[:3], goal, hyps)
        if hyps and hyps[0]["features"].shape[1] != feature_dim:
            raise DataError(f"goal features have {hyps[0]['features'].shape[1]} channels, the map "
                            f"{feature_dim}", f"goal '{goal.name}'", "the map's Gaussian predictor for the goal")
        heads = self.heads(feature_dim)
        for hyp in hyps:
            hyp["ball"] = bool(c.kernel_ball)
        Ks, masses, di, hi = [], [], [], []
        for j, hyp in enumerate(hyps):
            K, mass = voxelize_kernels(hyp, dirs, voxel, L, heads)
            Ks.append(K)
            # each kernel over its own mass: the score is the fraction of the goal surface it holds that meets
            # the scene. One mean mass per hypothesis capped the truth at its kernel's share of the mean: the
            # cube clips more of the goal along a grid axis than along a diagonal (bench coarse's goal: 73 vs a
            # mean of 101, so the truth scored 0.72 at a perfect fit; apartments 7 and 101, g=3: top-1 within
            # 1 m 38 -> 54% narrow, 58 -> 75% wide). Not for a frustum kernel: at most one of its J depth
            # samples per ray meets a surface, so its mass is mostly samples no fit can meet, and the cube clips
            # those far samples by direction: its own mass inflated the clipped kernels' scores. One mean mass
            # per hypothesis there (7-Scenes 0..299 without depth, g=2 trained: top-1 within 1 m 27 -> 60%,
            # top-5 60 -> 87%)
            masses.append(mass if hyp["kind"] == "depth" else np.full_like(mass, mass.mean()))
            di.append(np.arange(len(dirs)))
            hi.append(np.full(len(dirs), j))
        out = (torch.cat(Ks), np.concatenate(masses), np.concatenate(di), np.concatenate(hi), hyps)
        self._kernel_cache[tag] = (key, goal, out)
        return out

    def activation(self, embedding: dict, goal: GoalImage, method: Optional[str] = None, grid: Optional[dict] = None,
                   tag: str = "main", dirs=None, voxel=None, L=None):
        """The exact activation ``(N_total, X, Y, Z)`` (normalised by kernel mass) over every voxel of the
        search grid, by FFT or direct convolution; returns a dict (A, grid, z_idx, dir_index, hyp_index, hyps)."""
        import torch

        c = self.config
        voxel = c.voxel if voxel is None else voxel
        if grid is None:
            grid, S = self._scene(embedding, voxel)
        else:
            S = None
        heads = self.heads(grid["feature_dim"])
        K, mass, di, hi, hyps = self.kernels(goal, grid["feature_dim"], dirs, voxel, L, tag)
        with torch.no_grad():
            S = scene_tensor(grid, heads, c.scene_blur) if S is None else S
            z_idx = np.arange(grid["occ"].shape[2])
            method = method or ("fft" if c.method == "cascade" else c.method)
            if method == "fft":
                A = self._fft(S, K, kernel_key=(id(goal), goal.name, tag), variant=c.variant, z_out=z_idx)
            else:
                A = correlate_direct(S, K, c.variant, z_idx)
            A = A / torch.from_numpy(mass.astype(np.float32))[:, None, None, None]
        return {"A": A, "grid": grid, "S": S, "z_idx": z_idx, "dir_index": di, "hyp_index": hi, "hyps": hyps}

    def _z_ok(self, grid: dict) -> np.ndarray:
        """``(Z,)`` bool: search-voxel layers whose centre lies in ``camera_z_band`` (all when None)."""
        Z = grid["occ"].shape[2]
        band = self.config.camera_z_band
        if band is None:
            return np.ones(Z, bool)
        z = grid["origin"][2] + (np.arange(Z) + 0.5) * grid["voxel"]
        return (z >= float(band[0])) & (z <= float(band[1]))

    def _scene(self, embedding: dict, voxel: float):
        """``(grid, S)`` of the embedding at ``voxel``: kept while the same embedding arrays come back (several
        goals searched in one map, or a search repeated on an unchanged map); a new map recomputes them."""
        import torch

        arrs = (embedding["counts"], embedding["features"])
        key = (float(voxel), id(arrs[0]), id(arrs[1]), np.shape(arrs[0]), id(self._heads))
        hit = self._scene_cache.get(float(voxel))
        if hit is not None and hit[0] == key and hit[1][0] is arrs[0] and hit[1][1] is arrs[1]:
            return hit[2]
        grid = scene_grid(embedding, voxel, self.config.min_count)
        with torch.no_grad():
            S = scene_tensor(grid, self.heads(grid["feature_dim"]), self.config.scene_blur)
        key = key[:4] + (id(self._heads),)
        self._scene_cache[float(voxel)] = (key, arrs, (grid, S))
        return grid, S

    def search(self, embedding: dict, goal: GoalImage, hypotheses: Optional[list] = None,
               gaussians=None) -> CoarseResult:
        """Top-k candidates and S_a of ``goal`` in the map ``embedding``. ``hypotheses`` (tests, training): goal
        points already in the camera frame, as :func:`goal_hypotheses` returns them, used instead of lifting
        the photo. ``gaussians``: the map's Gaussians (or a zero-argument callable giving them, called only when
        used): a goal without depth is then found by the view search (:mod:`iglnav_geo.localize.coarse_verify`,
        ``view.enabled``) instead of the frustum kernel (which still answers where the view search finds no
        free position)."""
        check_goal(goal)
        has_depth = goal.depth is not None and np.count_nonzero(np.asarray(goal.depth) > 0) > 0
        if hypotheses is None and not has_depth and gaussians is not None and self.config.view.enabled:
            res = self.view_search(embedding, goal, gaussians() if callable(gaussians) else gaussians)
            if res.candidates:  # none: the map has no free lattice position, the frustum kernel answers
                return res
        t0 = time.perf_counter()
        c = self.config
        self._given_hyps = hypotheses
        if c.method == "cascade":
            pos, score, arg, grid, bev_src, hyps, di = self._cascade(embedding, goal)
        else:
            act = self.activation(embedding, goal)
            grid, hyps, di = act["grid"], act["hyps"], act["dir_index"]
            best, argn = act["A"].max(0)  # (X, Y, Z) over directions
            best = best.numpy()
            best[grid["occ"]] = -np.inf  # the camera sits in free space
            best[:, :, ~self._z_ok(grid)] = -np.inf
            pos = np.argwhere(np.isfinite(best))
            score = best[tuple(pos.T)]
            arg = argn.numpy()[tuple(pos.T)]
            bev_src = (best.max(2), grid)
        t_corr = time.perf_counter() - t0
        verify = c.verify > 0 and hyps[0]["kind"] == "depth"
        cands, kidx = self._nms(pos, score, arg, di, grid, embedding, max(c.top_k, c.verify) if verify else c.top_k)
        if verify:
            cands = self._verify(embedding, hyps, cands, kidx)
        bev, bev_origin, cell = self._bev(*bev_src, embedding)
        info = {"directions": int(len(self.dirs)), "kernels": int(len(self.dirs) * len(hyps)),
                "grid_shape": list(grid["occ"].shape), "search_voxel": c.voxel, "kernel_size": c.kernel_size,
                "variant": c.variant, "method": c.method, "positions_scored": int(len(pos)),
                "goal_kind": hyps[0]["kind"], "hfov_hypotheses_deg": [math.degrees(h["hfov"]) for h in hyps],
                "kernel_transforms_cached": bool(self._fft.last_cached), "correlation_seconds": t_corr,
                "heads": "trained" if getattr(self._heads, "trained", False) else "untrained",
                "verified": int(len(kidx)) if verify else 0, "search_seconds_before_verify": t_corr}
        return CoarseResult(cands, bev, bev_origin, cell, np.asarray(embedding["T_align"], np.float64),
                            time.perf_counter() - t0, info)

    def view_search(self, embedding: dict, goal: GoalImage, gaussians) -> CoarseResult:
        """The goal photo (no depth used) found by :class:`~iglnav_geo.localize.coarse_verify.ViewVerifier` in
        the map's Gaussians: top_k poses, and S_a from each lattice position's best score (the nearest
        position's, max over heights)."""
        from iglnav_geo.geometry.icosphere import direction_to_pitch_yaw

        t0 = time.perf_counter()
        c = self.config
        cams = goal_cameras(goal, c.hfov_hypotheses_deg)
        r = self.viewer.search(embedding, gaussians, np.ascontiguousarray(goal.rgb, np.uint8), cams, c.top_k)
        T_align = np.asarray(embedding["T_align"], np.float64)
        T_world_al = np.linalg.inv(T_align)
        cands = []
        for T, s in zip(r["T_al"], r["score"]):
            Tw = T_world_al @ T
            pitch, yaw = direction_to_pitch_yaw(T[:3, 2])
            cands.append(PoseCandidate(float(Tw[0, 3]), float(Tw[1, 3]), float(Tw[2, 3]), float(pitch), float(yaw),
                                       float(s), Tw))
        bev, origin, cell = self._view_bev(r["positions"], r["position_score"], embedding)
        info = {"goal_kind": "view", "hfov_hypotheses_deg": [math.degrees(cm.hfov) for cm in cams],
                "kernels": 0, "grid_shape": list(np.shape(embedding["counts"])), "views_scored": r["views"],
                "lattice_positions": int(len(r["positions"])), "method": "view", "search_voxel": c.voxel,
                "search_seconds_before_verify": 0.0, "verified": int(len(cands)),
                "camera_hypothesis": [int(i) for i in r["camera"]]}
        return CoarseResult(cands, bev, origin, cell, T_align, time.perf_counter() - t0, info)

    @staticmethod
    def _view_bev(positions: np.ndarray, score: np.ndarray, embedding: dict):
        """S_a on the embedding's grid from the view search's lattice scores: each cell the best score of the
        lattice column nearest to it, scaled to [0, 1] (0 with no finite score)."""
        from scipy.spatial import cKDTree

        X, Y = np.shape(embedding["counts"])[:2]
        cell = float(embedding["cell_size"])
        org = np.asarray(embedding["origin"], np.float64)[:2]
        bev = np.zeros((X, Y), np.float32)
        ok = np.isfinite(score)
        if not ok.any():
            return bev, org.copy(), cell
        cols, inv = np.unique(np.round(positions[ok, :2], 6), axis=0, return_inverse=True)
        best = np.full(len(cols), -np.inf)
        np.maximum.at(best, inv.reshape(-1), score[ok])
        lo, hi = best.min(), best.max()
        centres = np.stack(np.meshgrid(org[0] + (np.arange(X) + 0.5) * cell, org[1] + (np.arange(Y) + 0.5) * cell,
                                       indexing="ij"), -1).reshape(-1, 2)
        near = cKDTree(cols).query(centres)[1]
        bev[:] = ((best[near] - lo) / max(hi - lo, 1e-12)).reshape(X, Y)
        return bev, org.copy(), cell

    def _cascade(self, embedding: dict, goal: GoalImage):
        """Proposal pass (FFT, voxel x2, proposal_level directions) -> exact scores at the fine free voxels of
        the best ``proposals`` coarse cells, then at the free neighbours of the best ``climb`` scored voxels
        (``climb_rounds`` rounds)."""
        import torch

        c = self.config
        vc = 2 * c.voxel
        Lc = (c.kernel_size // 2) // 2 * 2 + 1
        coarse = self.activation(embedding, goal, method="fft", tag="proposal", dirs=self.proposal_dirs, voxel=vc,
                                 L=Lc)
        cb = coarse["A"].max(0).values.numpy()  # (Xc, Yc, Zc)
        fine, S_fine = self._scene(embedding, c.voxel)
        # a coarse cell can hold the camera only if one of its fine voxels is free
        free_c = np.floor((fine["origin"] + (np.argwhere(~fine["occ"]) + 0.5) * c.voxel - coarse["grid"]["origin"])
                          / vc).astype(np.int64)
        free_c = free_c[np.all((free_c >= 0) & (free_c < cb.shape), 1)]
        valid = np.zeros(cb.shape, bool)
        valid[tuple(free_c.T)] = True
        zc = coarse["grid"]["origin"][2] + (np.arange(cb.shape[2]) + 0.5) * vc
        band = c.camera_z_band
        if band is not None:  # a coarse cell whose z range meets the band
            valid[:, :, ~((zc + vc / 2 >= float(band[0])) & (zc - vc / 2 <= float(band[1])))] = False
        cb[~valid] = -np.inf
        order = np.argsort(cb.reshape(-1))[::-1][:min(c.proposals, int(valid.sum()))]
        cells = np.stack(np.unravel_index(order, cb.shape), 1)
        centres = coarse["grid"]["origin"] + (cells + 0.5) * vc
        sub = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)]) * (c.voxel / 2)
        pts = (centres[:, None] + sub[None]).reshape(-1, 3)
        fi = np.floor((pts - fine["origin"]) / c.voxel).astype(np.int64)
        fi = np.unique(fi, axis=0)
        K, mass, di, hi, hyps = self.kernels(goal, fine["feature_dim"])
        hit = self._kernel_cache.get("sparse")
        if hit is None or hit[0] is not K:
            hit = (K, sparse_kernels(K))
            self._kernel_cache["sparse"] = hit
        norm = torch.from_numpy(mass.astype(np.float32))[:, None]
        shape = np.array(fine["occ"].shape)
        z_ok = self._z_ok(fine)
        pos = np.zeros((0, 3), np.int64)
        score, arg = np.zeros(0), np.zeros(0, np.int64)
        for rnd in range(c.climb_rounds + 1):
            if rnd:  # climb: the 26 neighbours of the best scored voxels that are not scored yet
                top = pos[np.argsort(score)[::-1][:c.climb]]
                fi = np.unique((top[:, None] + _NEIGHBOURS[None]).reshape(-1, 3), axis=0)
                seen = np.zeros(int(np.prod(shape)), bool)
                seen[np.ravel_multi_index(tuple(pos.T), shape)] = True
                fi = fi[np.all((fi >= 0) & (fi < shape), 1)]
                fi = fi[~seen[np.ravel_multi_index(tuple(fi.T), shape)]]
            fi = fi[np.all((fi >= 0) & (fi < shape), 1)]
            fi = fi[~fine["occ"][tuple(fi.T)]]
            fi = fi[z_ok[fi[:, 2]]]
            if not len(fi):
                break
            with torch.no_grad():
                best, a = (score_at(S_fine, K, fi, hit[1]) / norm).max(0)
            pos = np.concatenate([pos, fi])
            score, arg = np.concatenate([score, best.numpy()]), np.concatenate([arg, a.numpy()])
        fi = pos
        cbev = cb.max(2)
        return fi, score, arg, fine, (cbev, coarse["grid"]), hyps, di

    def _nms(self, pos: np.ndarray, score: np.ndarray, arg: np.ndarray, dir_index: np.ndarray, grid: dict,
             embedding: dict, k: Optional[int] = None) -> tuple[list[PoseCandidate], list[int]]:
        """Top-``k`` (default top_k) camera voxels ``pos (M, 3)`` by ``score`` with non-maximum suppression in the
        ground plane; also each one's kernel index (direction and hypothesis)."""
        from iglnav_geo.geometry.icosphere import direction_to_pitch_yaw, rotation_from_direction

        c = self.config
        T_world_al = np.linalg.inv(np.asarray(embedding["T_align"], np.float64))
        xy = grid["origin"][:2] + (pos[:, :2] + 0.5) * grid["voxel"]
        live = np.isfinite(score).copy()
        out, kidx = [], []
        for _ in range(c.top_k if k is None else k):
            if not live.any():
                break
            m = int(np.flatnonzero(live)[np.argmax(score[live])])
            d = self.dirs[dir_index[arg[m]]]
            T = np.eye(4)
            T[:3, :3] = rotation_from_direction(d)
            T[:3, 3] = grid["origin"] + (pos[m] + 0.5) * grid["voxel"]
            Tw = T_world_al @ T
            pitch, yaw = direction_to_pitch_yaw(d)
            out.append(PoseCandidate(float(Tw[0, 3]), float(Tw[1, 3]), float(Tw[2, 3]), float(pitch), float(yaw),
                                     float(score[m]), Tw))
            kidx.append(int(arg[m]))
            live &= np.linalg.norm(xy - xy[m], axis=1) > c.nms_radius
        return out, kidx

    def _verify(self, embedding: dict, hyps: list, cands: list, kidx: list) -> list[PoseCandidate]:
        """Re-rank the candidates by :func:`verify_pose_scores`, the best ``verify_refine`` of them after a local
        pose search (:func:`refine_poses`); NMS again, top_k."""
        from iglnav_geo.geometry.icosphere import direction_to_pitch_yaw

        c = self.config
        if not cands:
            return cands
        arrs = (embedding["counts"], embedding["features"])
        hit = self._scene_cache.get("verify")
        if hit is not None and hit[0][0] is arrs[0] and hit[0][1] is arrs[1] and hit[1] == c.verify_sigma:
            vg = hit[2]
        else:
            vg = verify_grid(embedding, c.verify_sigma)
            self._scene_cache["verify"] = (arrs, c.verify_sigma, vg)
        T_align = np.asarray(embedding["T_align"], np.float64)
        vh = self._kernel_cache.get("verify_points")
        if vh is None or vh[0] is not hyps:
            vh = (hyps, [verify_points(h, float(embedding["cell_size"]), c.verify_points) for h in hyps])
            self._kernel_cache["verify_points"] = vh
        Ts = np.stack([T_align @ cand.T_world_cam for cand in cands])
        ss = np.zeros(len(cands))
        hyp_of = np.array(kidx) // len(self.dirs)
        for j in np.unique(hyp_of):
            m = np.flatnonzero(hyp_of == j)

            def score(R, t):
                return verify_pose_scores(vg, vh[1][j], R, t, c.verify_sigma, c.verify_colour_power)

            ss[m] = score(Ts[m, :3, :3], Ts[m, :3, 3])
            best = m[np.argsort(-ss[m], kind="stable")[:c.verify_refine]]
            if len(best):
                Ts[best], ss[best] = refine_poses(score, Ts[best])
        T_world_al = np.linalg.inv(T_align)
        out, kept = [], []
        for i in np.argsort(-ss, kind="stable"):
            if any(np.hypot(*(Ts[i][:2, 3] - Ts[k][:2, 3])) <= c.nms_radius for k in kept):
                continue
            kept.append(i)
            Tw = T_world_al @ Ts[i]
            pitch, yaw = direction_to_pitch_yaw(Ts[i][:3, 2])
            out.append(PoseCandidate(float(Tw[0, 3]), float(Tw[1, 3]), float(Tw[2, 3]), float(pitch), float(yaw),
                                     float(ss[i]), Tw))
            if len(out) == c.top_k:
                break
        return out

    def _bev(self, b: np.ndarray, grid: dict, embedding: dict):
        """S_a ``b (X', Y')`` (max over height and direction on a search grid) resampled to the embedding's grid
        (nearest search cell), scaled to [0, 1] (0: no valid candidate)."""
        ok = np.isfinite(b)
        s = np.zeros_like(b, dtype=np.float32)
        if ok.any():
            lo, hi = b[ok].min(), b[ok].max()
            s[ok] = (b[ok] - lo) / max(hi - lo, 1e-12)
        counts = np.asarray(embedding["counts"])
        X, Y = counts.shape[:2]
        cell = float(embedding["cell_size"])
        org = np.asarray(embedding["origin"], np.float64)[:2]
        gi = np.floor((org[0] + (np.arange(X) + 0.5) * cell - grid["origin"][0]) / grid["voxel"]).astype(int)
        gj = np.floor((org[1] + (np.arange(Y) + 0.5) * cell - grid["origin"][1]) / grid["voxel"]).astype(int)
        oki = (gi >= 0) & (gi < s.shape[0])
        okj = (gj >= 0) & (gj < s.shape[1])
        bev = np.zeros((X, Y), np.float32)
        bev[np.ix_(oki, okj)] = s[np.ix_(gi[oki], gj[okj])]
        return bev, org.copy(), cell


# ------------------------------------------------------------------------------------------------ verification
def verify_grid(embedding: dict, radius: float) -> dict:
    """The map at its own (fine) cell for :func:`verify_pose_scores`: ``occ`` (X, Y, Z) padded by the search
    window on every side and flattened, ``features (X*Y*Z, C)`` (the embedding's per-cell colour histograms),
    ``shape``, ``origin``, ``step (3,)``, and the window: the cell offsets within ``radius`` metres, nearest
    first (``offsets (K, 3)``, their flat steps in the padded grid ``off_flat``, their lengths ``off_dist``)."""
    counts = np.asarray(embedding["counts"])
    step = np.array([embedding["cell_size"], embedding["cell_size"], embedding["z_bin"]], np.float64)
    r = np.maximum(np.floor(radius / step + 1e-9).astype(int), 0)
    g = np.stack(np.meshgrid(*[np.arange(-k, k + 1) for k in r], indexing="ij"), -1).reshape(-1, 3)
    dist = np.linalg.norm(g * step, axis=1)
    keep = dist <= radius + 1e-9
    order = np.argsort(dist[keep], kind="stable")
    off, dist = g[keep][order], dist[keep][order]
    pad = np.pad(counts > 0, [(k, k) for k in r])
    ps = np.array(pad.shape)
    feats = np.asarray(embedding["features"], np.float32)
    feats = feats.reshape(-1, feats.shape[-1]) if feats.ndim == 4 else np.zeros((counts.size, 0), np.float32)
    return {"occ": pad.reshape(-1), "features": feats, "shape": np.array(counts.shape), "pad": r,
            "origin": np.asarray(embedding["origin"], np.float64), "step": step, "offsets": off,
            "off_flat": (off[:, 0] * ps[1] + off[:, 1]) * ps[2] + off[:, 2], "off_dist": dist,
            "padded_shape": ps}


def verify_pose_scores(vg: dict, hyp: dict, R: np.ndarray, t: np.ndarray, sigma: float,
                       colour_power: float) -> np.ndarray:
    """Render-free score of camera poses ``R (Q, 3, 3)`` (aligned <- camera), ``t (Q, 3)`` at the map's fine
    cell: the goal's weighted mean over its points of ``exp(-d^2 / 2 sigma^2) * BC^colour_power``, d the
    distance from the point's cell to the nearest occupied map cell within the grid's window (none: 0), BC the
    Bhattacharyya coefficient of the point's colour histogram and that cell's. Nothing else: space the goal
    sees empty is not checked (the trained voxel score has that term; here it did not change the ranking).
    ``(Q,)``."""
    P, F, w = hyp["v_points"], hyp["v_features"], hyp["v_weights"]
    shape, ps, pad = vg["shape"], vg["padded_shape"], vg["pad"]
    X = np.einsum("qij,mj->qmi", R, P) + t[:, None]
    idx = np.floor((X - vg["origin"]) / vg["step"]).astype(np.int64)
    ok = np.all((idx >= 0) & (idx < shape), axis=2)
    idx = np.where(ok[..., None], idx, 0)
    base = ((idx[..., 0] + pad[0]) * ps[1] + idx[..., 1] + pad[1]) * ps[2] + idx[..., 2] + pad[2]  # (Q, M)
    # the window search once per distinct cell (nearby poses share most of theirs)
    cells, inv = np.unique(base, return_inverse=True)
    hit = vg["occ"][cells[:, None] + vg["off_flat"]]  # (U, K), nearest offset first
    first = hit.argmax(1)
    found = hit[np.arange(len(cells)), first]
    inv = inv.reshape(base.shape)
    h = (np.exp(-0.5 * (vg["off_dist"][first] / sigma) ** 2) * found)[inv] * ok
    if F.shape[1]:
        near = np.stack(np.unravel_index(cells, tuple(ps)), 1) - pad + vg["offsets"][first]  # (U, 3)
        near = np.clip(near, 0, shape - 1)
        Fm = vg["features"][((near[:, 0] * shape[1] + near[:, 1]) * shape[2] + near[:, 2])[inv]]  # (Q, M, C)
        bc = np.sqrt(np.clip(Fm, 0, None) * np.clip(F, 0, None)[None]).sum(-1)
        h = h * bc ** colour_power
    return (h * w).sum(1) / max(w.sum(), 1e-9)


def refine_poses(score, T_al: np.ndarray, yaw_deg: float = 8.0, pitch_deg: float = 6.0, shift: float = 0.15,
                 rounds: tuple = (1.0, 0.5)) -> tuple:
    """Local search around aligned-frame roll-free camera poses ``T_al (K, 4, 4)`` maximising ``score(R (Q, 3,
    3), t (Q, 3)) -> (Q,)``: per round (steps scaled by each of ``rounds``) a 5 x 3 (yaw, pitch) grid of half-ranges
    ``yaw_deg`` / ``pitch_deg`` (about one level-3 direction step) at the current position, then the 27 positions
    ``shift`` metres apart at the new direction; all candidates at once. A start scores no less after it (its own
    pose is in every grid). Returns ``(T (K, 4, 4), score (K,))``."""
    from iglnav_geo.geometry.icosphere import pitch_yaw_from_rotation, rotation_from_pitch_yaw

    T_al = np.asarray(T_al, np.float64).reshape(-1, 4, 4)
    K = len(T_al)
    a, p = math.radians(yaw_deg), math.radians(pitch_deg)
    sh = np.stack(np.meshgrid(*([np.array([-1.0, 0.0, 1.0])] * 3), indexing="ij"), -1).reshape(-1, 3)
    pitch, yaw, _ = pitch_yaw_from_rotation(T_al[:, :3, :3])
    ang = np.stack([yaw, pitch], 1)  # (K, 2)
    t = T_al[:, :3, 3].copy()
    best = np.full(K, -np.inf)
    for f in rounds:
        d = np.stack(np.meshgrid(np.linspace(-a * f, a * f, 5), np.linspace(-p * f, p * f, 3), indexing="ij"),
                     -1).reshape(-1, 2)
        g = ang[:, None] + d[None]  # (K, 15, 2)
        sc = score(rotation_from_pitch_yaw(g[..., 1].ravel(), g[..., 0].ravel()),
                   np.repeat(t, len(d), 0)).reshape(K, len(d))
        ang = g[np.arange(K), sc.argmax(1)]
        ts = t[:, None] + sh[None] * (shift * f)  # (K, 27, 3)
        sc = score(np.repeat(rotation_from_pitch_yaw(ang[:, 1], ang[:, 0]), len(sh), 0),
                   ts.reshape(-1, 3)).reshape(K, len(sh))
        i = sc.argmax(1)
        t, best = ts[np.arange(K), i], sc[np.arange(K), i]
    Tn = np.tile(np.eye(4), (K, 1, 1))
    Tn[:, :3, :3] = rotation_from_pitch_yaw(ang[:, 1], ang[:, 0])
    Tn[:, :3, 3] = t
    return Tn, best


def verify_points(hyp: dict, cell: float, max_points: int, seed: int = 0) -> dict:
    """The hypothesis' points merged at ``cell`` and subsampled to ``max_points`` (seeded), for verification."""
    P, F, w = _thin(hyp["points"], hyp["features"], hyp["weights"], cell)
    rng = np.random.default_rng(seed)
    if len(P) > max_points:
        i = rng.choice(len(P), max_points, replace=False)
        P, F, w = P[i], F[i], w[i]
    return {**hyp, "v_points": P, "v_features": F, "v_weights": np.minimum(w, 1.0)}
