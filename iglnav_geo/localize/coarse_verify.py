"""Coarse search for a goal photo without depth: the map's colours seen from a lattice of free positions,
compared with the photo over every sampled yaw and pitch (normalised cross-correlation), best positions refined.

Without depth the frustum kernel of :mod:`iglnav_geo.localize.coarse` spreads each pixel along its ray and scores
near chance (on a tuning apartment its top-10 candidates held one view that overlapped the goal's, for 1 goal in
12); what the photo does show is its colour layout. Steps of :meth:`ViewVerifier.search`:

  1. points: the map's Gaussians with opacity >= ``min_opacity``, merged at ``merge_m`` (mean position and DC
     colour), in the embedding's gravity-aligned frame (kept while the same Gaussians come back);
  2. positions: a lattice of ``lattice_m`` in x, y over the embedding's grid, at heights ``lattice_z_m`` apart
     above its floor (the ``floor_percentile`` of the occupied heights) and below its top; a position must be
     ``clearance_cells`` cells away from any occupied cell and above an occupied one (the floor or furniture
     under it was seen); a map with fewer than ``min_positions`` positions gets half the steps (down to
     ``lattice_min_m``); the caller may add positions (the frustum search's candidates);
  3. panoramas: per position the nearest merged point of each (azimuth, elevation) bin of ``bin_deg`` within
     ``max_range_m`` (a z-buffered point splat, a numba kernel parallel over positions): ``(P, E, A, 3)``
     colours and a validity mask;
  4. scores: the photo shrunk to ``goal_width`` pixels wide, each pixel's ray rotated by every pitch of
     ``pitches_deg`` (roll 0) and every yaw ``yaw_step_deg`` apart (a shift of the panorama's azimuth), the NCC
     of the photo's colours with the panorama's at those rays, over the rays the panorama covers (none below
     ``min_coverage``: 0; a numba kernel);
     a screening pass first (``screen_width``, ``screen_pitches_deg``, ``screen_yaw_step_deg``) over every
     position, the full pass at the best ``screen_keep``;
  5. refinement: the best ``refine`` positions (after non-maximum suppression at ``nms_radius``) get panoramas
     at the 3 x 3 ground-plane offsets ``refine_m`` apart, then at ``refine_z_m`` above and below the best
     (``refine_rounds`` rounds, both steps halving, the best ``refine_keep`` going on after the first), scored
     again at yaws and pitches within ``refine_turn_deg`` of the start's; these panoramas splat only the
     points in the start's view cone (the widest goal camera's half-diagonal, the turn and ``cone_margin_deg``)
     or near it (with ``polish``, the answers of step 6 still at lattice positions get it too);
  6. output: the best poses (position, yaw, pitch), NMS at ``top_nms_m`` in the ground plane (distinct places),
     best first, and each lattice position's best score (for the BEV map).

Cost (2 cores): steps 1-3 once per map (the same Gaussians and embedding objects; :meth:`ViewVerifier.prepare`
builds them ahead of a search), steps 4-6 per search; the figures are in docs/tuning.md. A growing map continues
the previous map's splat (``incremental``, :func:`lattice_update`): a position at the same coordinates whose
nearest points are all still there splats only the merged cubes that are new (or whose centre moved more than
``lattice_tol_m``); the other positions are splatted again.

Shapes: P positions, E x A panorama bins, n photo pixels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError, DataError


@dataclass
class CoarseVerifyConfig(ConfigBase):
    """The view search's settings (the steps of the module docstring); the rationale of each default is in
    docs/tuning.md."""

    enabled: bool = True                    # goals without depth use this search (False: the frustum kernel)
    lattice_m: float = 0.5                  # lattice step in x and y, metres
    lattice_z_m: float = 0.6                # lattice step in height above the floor, metres
    min_positions: int = 0                  # fewer free positions than this: both steps halve (a small map)
    lattice_min_m: float = 0.2              # ... down to this lattice step, metres
    floor_percentile: float = 5.0           # the floor: this percentile of the occupied cells' heights
    clearance_cells: int = 2                # a position is this many map cells from any occupied cell
    merge_m: float = 0.05                   # Gaussians merged at this cell before splatting, metres
    min_opacity: float = 0.3                # Gaussians below this opacity are not splatted
    max_range_m: float = 10.0               # points farther from a position are not splatted, metres
    bin_deg: float = 3.0                    # panorama bin (azimuth and elevation), degrees
    elevation_deg: float = 75.0             # panoramas span elevations -this..+this, degrees
    goal_width: int = 32                    # the photo is compared at this width, pixels
    pitches_deg: tuple = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)  # camera pitches tried, degrees
    yaw_step_deg: float = 6.0               # camera yaws tried, this far apart (a multiple of bin_deg), degrees
    min_coverage: float = 0.7               # a view scores only where its panorama covers this share of the rays
    screen_width: int = 16                  # screening pass over every position: the photo at this width,
    screen_pitches_deg: tuple = (-20.0, 0.0, 20.0)  # these pitches and
    screen_yaw_step_deg: float = 12.0       # these yaws; the best screen_keep positions get the full pass
    screen_keep: int = 300
    refine: int = 6                         # the best this many positions get a local search
    refine_m: float = 0.35                  # first step of the local search, metres
    refine_rounds: int = 2                  # local search rounds (the step halves each round)
    refine_turn_deg: float = 12.0           # the local search's yaws and pitches: within this of the start's
    refine_z_m: float = 0.3                 # the local search's height offsets (+-this, halving; 0: none), metres
    refine_keep: int = 3                    # local search rounds after the first: only the best this many
    polish: bool = False                    # the returned candidates still at lattice positions get it too
    cone_margin_deg: float = 15.0           # the local search splats the points within this of the start's view
    nms_radius: float = 0.5                 # non-maximum suppression radius of the local search's starts, metres
    top_nms_m: float = 1.0                  # ... and of the candidates returned (ground plane), metres
    incremental: bool = True                # a new map continues the previous map's lattice splat
    lattice_tol_m: float = 0.0              # ... a merged point moved this little is the same point, metres

    def validate(self) -> "CoarseVerifyConfig":
        checks = [
            ("lattice_m", self.lattice_m > 0, "> 0 metres"), ("lattice_z_m", self.lattice_z_m > 0, "> 0 metres"),
            ("floor_percentile", 0 <= self.floor_percentile <= 100, "in 0..100"),
            ("clearance_cells", self.clearance_cells >= 0, ">= 0 cells"), ("merge_m", self.merge_m > 0, "> 0 metres"),
            ("min_opacity", 0 <= self.min_opacity < 1, "in [0, 1)"),
            ("max_range_m", self.max_range_m > 0, "> 0 metres"), ("bin_deg", 0 < self.bin_deg <= 30, "in (0, 30]"),
            ("elevation_deg", 0 < self.elevation_deg <= 90, "in (0, 90]"),
            ("goal_width", self.goal_width >= 4, ">= 4 pixels"),
            ("pitches_deg", len(self.pitches_deg) > 0 and all(abs(float(p)) < 90 for p in self.pitches_deg),
             "pitches in (-90, 90) degrees"),
            ("yaw_step_deg", self.yaw_step_deg >= self.bin_deg, ">= bin_deg"),
            ("min_coverage", 0 <= self.min_coverage <= 1, "in 0..1"), ("refine", self.refine >= 0, ">= 0"),
            ("screen_width", self.screen_width >= 4, ">= 4 pixels"), ("screen_keep", self.screen_keep >= 1, ">= 1"),
            ("screen_pitches_deg", len(self.screen_pitches_deg) > 0
             and all(abs(float(p)) < 90 for p in self.screen_pitches_deg), "pitches in (-90, 90) degrees"),
            ("screen_yaw_step_deg", self.screen_yaw_step_deg >= self.bin_deg, ">= bin_deg"),
            ("refine_m", self.refine_m > 0, "> 0 metres"), ("refine_rounds", self.refine_rounds >= 1, ">= 1"),
            ("refine_turn_deg", 0 < self.refine_turn_deg <= 90, "in (0, 90] degrees"),
            ("refine_z_m", self.refine_z_m >= 0, ">= 0 metres"), ("cone_margin_deg", self.cone_margin_deg >= 0, ">= 0"),
            ("refine_keep", self.refine_keep >= 1, ">= 1"), ("min_positions", self.min_positions >= 0, ">= 0"),
            ("lattice_min_m", 0 < self.lattice_min_m <= self.lattice_m, "in (0, lattice_m] metres"),
            ("nms_radius", self.nms_radius >= 0, ">= 0 metres"), ("top_nms_m", self.top_nms_m >= 0, ">= 0 metres"),
            ("lattice_tol_m", 0 <= self.lattice_tol_m < self.merge_m, "in [0, merge_m) metres"),
        ]
        for name, ok, exp in checks:
            if not ok:
                raise ConfigError(f"coarse view option {name} is {getattr(self, name)!r}", f"view.{name}", exp)
        return self


# ------------------------------------------------------------------------------------------------ the map
def map_points(gaussians, T_align: np.ndarray, merge_m: float, min_opacity: float) -> tuple:
    """The Gaussians' centres in the aligned frame and DC colours, opacity >= ``min_opacity``, merged per
    ``merge_m`` cube: ``(points (M, 3) float32, colours (M, 3) float32 in [0, 1])`` (M = 0: none that opaque)."""
    return keyed_points(gaussians, T_align, merge_m, min_opacity)[1:]


KEY_BITS = 21  # bits per axis of a merged cube's packed code (+-2^20 cubes around the aligned origin)


def keyed_points(gaussians, T_align: np.ndarray, merge_m: float, min_opacity: float) -> tuple:
    """:func:`map_points` with each merged cube's packed code (sorted; the same code is the same cube in
    another map of the same frame): ``(codes (M,) int64, points, colours)``."""
    from iglnav_geo.geometry.sh import SH_C0

    def arr(v):
        return v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)

    means, sh, op = arr(gaussians.means), arr(gaussians.sh), arr(gaussians.opacities).reshape(-1)
    keep = op >= min_opacity
    if not keep.any():
        return np.zeros(0, np.int64), np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    T = np.asarray(T_align, np.float64)
    P = means[keep].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    C = np.clip(0.5 + SH_C0 * sh[keep, 0].astype(np.float64), 0.0, 1.0)
    half = 1 << (KEY_BITS - 1)
    key = np.floor(P / merge_m).astype(np.int64) + half
    if key.min() < 0 or key.max() >= 2 * half:
        raise DataError(f"a map point {float(np.abs(P).max()):.0f} m from the aligned origin", "coarse view points",
                        f"within {half * merge_m:.0f} m")
    codes, inv, cnt = np.unique((key[:, 0] << (2 * KEY_BITS)) | (key[:, 1] << KEY_BITS) | key[:, 2],
                                return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    n = len(cnt)
    Pm = np.stack([np.bincount(inv, P[:, k], n) for k in range(3)], 1) / cnt[:, None]
    Cm = np.stack([np.bincount(inv, C[:, k], n) for k in range(3)], 1) / cnt[:, None]
    return codes, Pm.astype(np.float32), Cm.astype(np.float32)


def lattice_positions(embedding: dict, cfg: CoarseVerifyConfig) -> np.ndarray:
    """Free lattice positions ``(P, 3)`` (aligned frame) of the embedding's grid (step 2 of the module
    docstring); a map with fewer than ``min_positions`` gets the lattice at half the steps (again, down to
    ``lattice_min_m``)."""
    step, step_z = cfg.lattice_m, cfg.lattice_z_m
    pos = free_lattice(embedding, cfg, step, step_z)
    while len(pos) < cfg.min_positions and 0.5 * step >= cfg.lattice_min_m - 1e-9:
        step, step_z = 0.5 * step, 0.5 * step_z
        pos = free_lattice(embedding, cfg, step, step_z)
    return pos


def free_lattice(embedding: dict, cfg: CoarseVerifyConfig, step_m: float, step_z_m: float) -> np.ndarray:
    """Free positions ``(P, 3)`` of a lattice ``step_m`` apart in x, y and ``step_z_m`` in height (the clearance,
    floor and support rules of ``cfg``)."""
    from scipy.ndimage import binary_dilation

    occ = np.asarray(embedding["counts"]) > 0
    if not occ.any():
        raise DataError("the map embedding is empty", "embedding", "a map with at least one Gaussian")
    cell, zb = float(embedding["cell_size"]), float(embedding["z_bin"])
    org = np.asarray(embedding["origin"], np.float64)
    zs = np.argwhere(occ)[:, 2]
    floor = float(np.percentile(zs, cfg.floor_percentile))
    top = float(zs.max())
    dz = step_z_m / zb
    layers = [int(round(floor + dz * (k + 1))) for k in range(int((top - floor) / dz) + 1)
              if floor + dz * (k + 1) <= top - 0.5 * dz]
    layers = layers or [int(round(0.5 * (floor + top)))]
    near = binary_dilation(occ, iterations=cfg.clearance_cells) if cfg.clearance_cells else occ
    below = np.maximum.accumulate(occ, axis=2)  # an occupied cell at or under each cell
    step = max(1, int(round(step_m / cell)))
    ii, jj = np.meshgrid(np.arange(step // 2, occ.shape[0], step), np.arange(step // 2, occ.shape[1], step),
                         indexing="ij")
    out = []
    for k in layers:
        ok = ~near[ii, jj, k] & below[ii, jj, max(k - 1, 0)]
        idx = np.stack([ii[ok], jj[ok], np.full(int(ok.sum()), k)], 1)
        out.append(org + (idx + 0.5) * np.array([cell, cell, zb]))
    return np.concatenate(out) if out else np.zeros((0, 3))


_KERNELS: dict = {}
PARALLEL_POSITIONS = 32  # more panoramas than this in one call: threads over positions (a lattice, not a local search)


def _kernels() -> dict:
    """numba kernels (compiled on first use, cached on disk): the z-buffered point splat of :func:`panoramas`,
    parallel over positions, and the NCC of :func:`view_scores`."""
    from iglnav_geo.render.project_kernels import prefer_openmp

    prefer_openmp()  # before numba's first parallel launch (its TBB check warns)
    if _KERNELS:
        return _KERNELS
    import numba as nb

    _KERNELS["splat"], _KERNELS["splat_parallel"] = _splat_kernel(nb)
    _KERNELS["ncc"] = _ncc_kernel(nb)
    return _KERNELS


def _splat_kernel(nb):
    """The z-buffered point splat: per position the nearest point of each (elevation, azimuth) bin, from the
    squared ranges ``near`` and winners ``win (P, E * A)`` already there (the points' own numbers in ``index``);
    one thread, and parallel over positions (a lattice)."""

    @nb.njit(cache=True, fastmath=True, inline="always")
    def atan2(y, x):  # a polynomial arctan2, |error| < 1e-5 rad (bins are 3 deg)
        ax, ay = abs(x), abs(y)
        mx, mn = max(ax, ay), min(ax, ay)
        if mx == 0.0:
            return 0.0
        t = mn / mx
        q = t * t
        r = ((-0.0464964749 * q + 0.15931422) * q - 0.327622764) * q * t + t
        if ay > ax:
            r = 0.5 * math.pi - r
        if x < 0.0:
            r = math.pi - r
        return -r if y < 0.0 else r

    @nb.njit(cache=True, fastmath=True)
    def one(points, index, positions, i, NE, NA, b, el0, rmax, near, win):
        rmax2 = rmax * rmax
        cx, cy, cz = positions[i, 0], positions[i, 1], positions[i, 2]
        for k in range(points.shape[0]):
            dx, dy, dz = points[k, 0] - cx, points[k, 1] - cy, points[k, 2] - cz
            h2 = dx * dx + dy * dy
            r2 = h2 + dz * dz
            if r2 <= 1e-6 or r2 >= rmax2:
                continue
            el = int(math.floor((atan2(dz, math.sqrt(h2)) + el0) / b))
            if el < 0 or el >= NE:
                continue
            az = int(math.floor((atan2(dy, dx) + math.pi) / b)) % NA
            key = el * NA + az
            if r2 < near[i, key]:
                near[i, key] = r2
                win[i, key] = index[k]

    @nb.njit(cache=True, fastmath=True, parallel=True)
    def splat_parallel(points, index, positions, NE, NA, b, el0, rmax, near, win):
        for i in nb.prange(positions.shape[0]):
            one(points, index, positions, i, NE, NA, b, el0, rmax, near, win)

    @nb.njit(cache=True, fastmath=True)
    def splat(points, index, positions, NE, NA, b, el0, rmax, near, win):
        for i in range(positions.shape[0]):
            one(points, index, positions, i, NE, NA, b, el0, rmax, near, win)

    return splat, splat_parallel


def _ncc_kernel(nb):
    """The NCC of the photo's colours with a panorama's at the rays ``idx (Y, n)``, per position and yaw (one
    thread: the local search makes many small calls, where threads cost more CPU than they save)."""

    @nb.njit(cache=True, fastmath=True)
    def ncc(flat, valid, idx, g, min_count, out):
        Y, n = idx.shape
        for q in range(flat.shape[0] * Y):
            i, y = q // Y, q % Y
            cnt = s0 = s1 = s2 = g0 = g1 = g2 = sg = ss = gg = 0.0
            for j in range(n):
                k = idx[y, j]
                if valid[i, k]:
                    a0, a1, a2 = flat[i, k, 0], flat[i, k, 1], flat[i, k, 2]
                    e0, e1, e2 = g[j, 0], g[j, 1], g[j, 2]
                    cnt += 1.0
                    s0 += a0
                    s1 += a1
                    s2 += a2
                    g0 += e0
                    g1 += e1
                    g2 += e2
                    sg += a0 * e0 + a1 * e1 + a2 * e2
                    ss += a0 * a0 + a1 * a1 + a2 * a2
                    gg += e0 * e0 + e1 * e1 + e2 * e2
            if cnt < min_count or cnt < 1.0:
                continue
            cov = sg - (s0 * g0 + s1 * g1 + s2 * g2) / cnt
            vs = ss - (s0 * s0 + s1 * s1 + s2 * s2) / cnt
            vg = gg - (g0 * g0 + g1 * g1 + g2 * g2) / cnt
            if vs > 1e-4 * cnt and vg > 1e-4 * cnt:
                out[i, y] = min(1.0, max(-1.0, cov / math.sqrt(max(vs * vg, 1e-12))))

    return ncc


def panorama_shape(cfg: CoarseVerifyConfig) -> tuple:
    """``(E, A)``: the panorama's elevation and azimuth bins."""
    return int(round(2 * cfg.elevation_deg / cfg.bin_deg)), int(round(360.0 / cfg.bin_deg))


def splat_state(points: np.ndarray, positions: np.ndarray, cfg: CoarseVerifyConfig, near=None, win=None,
                index=None) -> tuple:
    """The z-buffered splat's state after the points: ``(near (P, E * A) float32 squared ranges, win (P, E * A)
    int32 winners)``, continued from ``near`` / ``win`` when given (updated in place); a winner is the point's
    number in ``index`` (default: its row)."""
    NE, NA = panorama_shape(cfg)
    P = len(positions)
    if near is None:
        near = np.full((P, NE * NA), np.inf, np.float32)
        win = np.full((P, NE * NA), -1, np.int32)
    if P and len(points):
        index = np.arange(len(points), dtype=np.int32) if index is None else np.asarray(index, np.int32)
        kernel = _kernels()["splat_parallel" if P > PARALLEL_POSITIONS else "splat"]
        kernel(np.ascontiguousarray(points, np.float32), index, np.ascontiguousarray(positions, np.float32), NE,
               NA, math.radians(cfg.bin_deg), math.radians(cfg.elevation_deg), float(cfg.max_range_m), near, win)
    return near, win


def gather(win: np.ndarray, colours: np.ndarray, cfg: CoarseVerifyConfig) -> tuple:
    """Panoramas from the splat's winners: ``(colours (P, E, A, 3) float32, valid (P, E, A) bool)``."""
    NE, NA = panorama_shape(cfg)
    P = len(win)
    valid = win >= 0
    pano = np.zeros((P, NE * NA, 3), np.float32)
    if len(colours):
        pano[valid] = colours[win[valid]]
    return pano.reshape(P, NE, NA, 3), valid.reshape(P, NE, NA)


def panoramas(points: np.ndarray, colours: np.ndarray, positions: np.ndarray, cfg: CoarseVerifyConfig) -> tuple:
    """Per position the colour of the nearest point in each (elevation, azimuth) bin within ``max_range_m``:
    ``(colours (P, E, A, 3) float32, valid (P, E, A) bool)``."""
    return gather(splat_state(points, positions, cfg)[1], colours, cfg)


def lattice_update(state: Optional[dict], codes: np.ndarray, points: np.ndarray, positions: np.ndarray,
                   cfg: CoarseVerifyConfig) -> tuple:
    """The lattice's splat state for the map's merged points (``codes`` and ``points`` of :func:`keyed_points`)
    at ``positions``, from the previous map's ``state`` (None: from scratch): a position at the same (float32)
    coordinates whose winners are all still there keeps its bins and splats only the new points; the others
    (new positions, or a winner gone) splat every point. A cube whose centre moved by at most ``lattice_tol_m``
    keeps its previous centre (0: only the same centre is the same point, and the state equals a build from
    scratch but for ties in range). Returns ``(state, info)``: the state (``codes``, ``ref`` centres splatted,
    ``pos32``, ``near``, ``win``) and the counts of positions reused / splatted and of points splatted anew."""
    NE, NA = panorama_shape(cfg)
    P, M = len(positions), len(codes)
    pos32 = np.ascontiguousarray(positions, np.float32)
    ref = np.array(points, np.float32).reshape(-1, 3)
    added = np.arange(M)
    near = np.full((P, NE * NA), np.inf, np.float32)
    win = np.full((P, NE * NA), -1, np.int32)
    fresh = np.ones(P, bool)
    if state is not None and len(state["codes"]) and M and P:
        j = np.searchsorted(state["codes"], codes).clip(0, len(state["codes"]) - 1)
        same = state["codes"][j] == codes
        same[same] = np.abs(state["ref"][j[same]] - ref[same]).max(1) <= cfg.lattice_tol_m
        ref[same] = state["ref"][j[same]]
        to_new = np.full(len(state["codes"]) + 1, -1, np.int32)  # the last entry: a bin without a winner (-1)
        to_new[j[same]] = np.nonzero(same)[0]
        added = np.nonzero(~same)[0]
        rows = {r.tobytes(): k for k, r in enumerate(state["pos32"])}
        pairs = [(i, rows[r.tobytes()]) for i, r in enumerate(pos32) if r.tobytes() in rows]
        if pairs:
            i, k = np.array(pairs).T
            w = state["win"][k]
            nw = to_new[w]
            ok = ~np.any((w >= 0) & (nw < 0), axis=1)  # no bin's nearest point gone (or moved)
            i, k = i[ok], k[ok]
            near[i], win[i], fresh[i] = state["near"][k], nw[ok], False
    for rows, pts, idx in ((fresh, ref, None), (~fresh, ref[added], added)):
        if rows.any() and len(pts):
            n, w = near[rows], win[rows]
            splat_state(pts, pos32[rows], cfg, n, w, idx)
            near[rows], win[rows] = n, w
    info = {"positions_reused": int((~fresh).sum()), "positions_splatted": int(fresh.sum()),
            "points_added": int(len(added)), "points": int(M)}
    return {"codes": np.asarray(codes), "ref": ref, "pos32": pos32, "near": near, "win": win}, info


# ------------------------------------------------------------------------------------------------ the photo
def goal_samples(rgb: np.ndarray, camera, width: int) -> tuple:
    """The photo shrunk to ``width`` pixels wide: ``(colours (n, 3) float32 in [0, 1], rays (n, 3) unit, camera
    frame)``."""
    import cv2

    H, W = rgb.shape[:2]
    w = min(int(width), W)
    h = max(2, int(round(w * H / W)))
    small = cv2.resize(np.ascontiguousarray(rgb), (w, h), interpolation=cv2.INTER_AREA)
    sx, sy = w / W, h / H
    fx, fy = camera.fx * sx, camera.fy * sy
    cx, cy = (camera.cx + 0.5) * sx - 0.5, (camera.cy + 0.5) * sy - 0.5
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u.ravel() - cx) / fx, (v.ravel() - cy) / fy, np.ones(u.size)], 1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    return small.reshape(-1, 3).astype(np.float32) / 255.0, rays


def view_scores(pano: np.ndarray, valid: np.ndarray, colours: np.ndarray, rays: np.ndarray, pitches_deg,
                yaw_step_deg: float, bin_deg: float, elevation_deg: float, min_coverage: float,
                yaw_window: Optional[tuple] = None) -> tuple:
    """The best NCC of the photo over the sampled pitches and yaws at each panorama: ``(score (P,), yaw (P,),
    pitch (P,))`` (radians, aligned frame) over ``pitches_deg`` and yaws ``yaw_step_deg`` apart, on panoramas of
    ``bin_deg`` bins spanning +-``elevation_deg``. NCC over the covered rays with their own means (per
    channel); below ``min_coverage`` covered rays a view scores 0. ``yaw_window`` ``(centre, half)`` (radians):
    only the yaws within ``half`` of ``centre``."""
    from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw

    P, NE, NA = valid.shape
    b = math.radians(bin_deg)
    shifts = np.arange(0, NA, max(1, int(round(yaw_step_deg / bin_deg))))
    if yaw_window is not None:
        off = (shifts * b - yaw_window[0] + math.pi) % (2 * math.pi) - math.pi
        shifts = shifts[np.abs(off) <= yaw_window[1] + 1e-9]
    g = colours.astype(np.float32)
    n = len(g)
    flat = np.ascontiguousarray(pano.reshape(P, NE * NA, 3), np.float32)
    valid_flat = valid.reshape(P, NE * NA)
    best = np.full(P, -np.inf)
    arg_yaw, arg_pitch = np.zeros(P), np.zeros(P)
    for p in np.radians(np.asarray(pitches_deg, np.float64)):
        ra = rays @ rotation_from_pitch_yaw(p, 0.0).T
        az = np.floor((np.arctan2(ra[:, 1], ra[:, 0]) + math.pi) / b).astype(np.int64)
        el = np.floor((np.arcsin(np.clip(ra[:, 2], -1, 1)) + math.radians(elevation_deg)) / b).astype(np.int64)
        el = el.clip(0, NE - 1)
        idx = el[None, :] * NA + (az[None, :] + shifts[:, None]) % NA  # (Y, n)
        ncc = np.zeros((P, len(shifts)))
        # NCC over the covered rays; a flat patch of either image (variance near 0 per ray) scores 0
        _kernels()["ncc"](flat, valid_flat, idx, g, float(min_coverage * n), ncc)
        j = ncc.argmax(1)
        s = ncc[np.arange(P), j]
        up = s > best
        best[up], arg_yaw[up], arg_pitch[up] = s[up], shifts[j[up]] * b, p
    return best, arg_yaw, arg_pitch


def nms_order(positions: np.ndarray, score: np.ndarray, radius: float, k: int) -> list:
    """Indices of the best ``k`` positions, best first, none within ``radius`` (ground plane) of a better one."""
    out: list = []
    for i in np.argsort(-score, kind="stable"):
        if not np.isfinite(score[i]):
            break
        if all(np.hypot(*(positions[i, :2] - positions[j, :2])) > radius for j in out):
            out.append(int(i))
            if len(out) == k:
                break
    return out


# ------------------------------------------------------------------------------------------------ the search
class ViewVerifier:
    """The view search of a goal photo without depth (module docstring). Keeps the merged points and the
    lattice's panoramas while the same Gaussians and embedding come back (several goals in one map)."""

    def __init__(self, config: Optional[CoarseVerifyConfig] = None):
        self.config = (config or CoarseVerifyConfig()).validate()
        self._cache: dict = {}
        self.lattice_info: dict = {}  # the last lattice build's counts (:func:`lattice_update`)

    def _lattice(self, embedding: dict, gaussians) -> tuple:
        """``(merged points, positions, panoramas)`` of this map: cached while the same Gaussians and embedding
        objects come back; a new map continues the previous map's splat (:func:`lattice_update`, with
        ``incremental``): positions and points already splatted are not splatted again."""
        key = (id(gaussians), len(gaussians), id(embedding["counts"]), np.shape(embedding["counts"]))
        hit = self._cache.get("lattice")
        if hit is not None and hit[0] == key and hit[1][0] is gaussians and hit[1][1] is embedding["counts"]:
            return hit[2]
        c = self.config
        codes, P, C = keyed_points(gaussians, embedding["T_align"], c.merge_m, c.min_opacity)
        pos = lattice_positions(embedding, c)
        state, self.lattice_info = lattice_update(self._cache.get("state") if c.incremental else None, codes, P,
                                                  pos, c)
        out = ((P, C), pos, gather(state["win"], C, c))
        self._cache["state"] = state
        self._cache["lattice"] = (key, (gaussians, embedding["counts"]), out)
        return out

    def prepare(self, embedding: dict, gaussians) -> int:
        """Builds (or finds cached) the lattice's panoramas of this map; returns the number of positions. A
        search on the same map (the same Gaussians and embedding objects) then reuses them."""
        return int(len(self._lattice(embedding, gaussians)[1]))

    def search(self, embedding: dict, gaussians, rgb: np.ndarray, cameras: list, top_k: int,
               extra_positions: Optional[np.ndarray] = None) -> dict:
        """Best poses of the photo ``rgb`` for each camera hypothesis in ``cameras``: a dict of ``T_al (K, 4, 4)``
        (aligned frame, best first), ``score (K,)``, ``camera (K,)`` (index into ``cameras``), ``positions
        (P, 3)`` and ``position_score (P,)`` (the lattice's best score per position), ``views`` (positions
        scored)."""
        from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw

        c = self.config
        pts, pos, (pano, valid) = self._lattice(embedding, gaussians)
        if extra_positions is not None and len(extra_positions):
            xp = np.asarray(extra_positions, np.float64).reshape(-1, 3)
            xpan, xval = panoramas(*pts, xp, c)
            pos, pano, valid = np.concatenate([pos, xp]), np.concatenate([pano, xpan]), np.concatenate([valid, xval])
        if not len(pos) or not len(pts[0]):  # nothing to compare with: the caller falls back
            return {"T_al": np.zeros((0, 4, 4)), "score": np.zeros(0), "camera": np.zeros(0, int),
                    "positions": pos, "position_score": np.zeros(0), "views": 0}
        full = [goal_samples(rgb, cam, c.goal_width) for cam in cameras]
        screen = [goal_samples(rgb, cam, c.screen_width) for cam in cameras]
        lattice_score = self._score_all(pano, valid, screen, c.screen_pitches_deg, c.screen_yaw_step_deg)[0]
        sel = np.argsort(-lattice_score, kind="stable")[:c.screen_keep]
        sc = np.full(len(pos), -np.inf)
        yaw, pitch, ci = np.zeros(len(pos)), np.zeros(len(pos)), np.zeros(len(pos), int)
        sc[sel], yaw[sel], pitch[sel], ci[sel] = self._score_all(pano[sel], valid[sel], full, c.pitches_deg,
                                                                 c.yaw_step_deg)
        views = n_lat = len(pos)
        top, done = nms_order(pos, sc, c.nms_radius, c.refine), set()
        for _ in range(2 if c.polish else 1):  # polish: the answers still at lattice positions are refined too
            if top:
                rp, rs, ry, rpi, rc, n = self._refine(pts, pos[top], yaw[top], pitch[top], full)
                pos, sc = np.concatenate([pos, rp]), np.concatenate([sc, rs])
                yaw, pitch, ci = np.concatenate([yaw, ry]), np.concatenate([pitch, rpi]), np.concatenate([ci, rc])
                views += n
                done.update(top)
            keep = nms_order(pos, sc, c.top_nms_m, top_k)
            top = [i for i in keep if i < n_lat and i not in done]
        T = np.tile(np.eye(4), (len(keep), 1, 1))
        if keep:
            T[:, :3, :3] = rotation_from_pitch_yaw(pitch[keep], yaw[keep])
            T[:, :3, 3] = pos[keep]
        return {"T_al": T, "score": sc[keep], "camera": ci[keep].astype(int), "positions": pos[:len(lattice_score)],
                "position_score": lattice_score, "views": int(views)}

    def _score_all(self, pano, valid, samples, pitches_deg, yaw_step_deg, yaw_window=None) -> tuple:
        """Best score, yaw, pitch and camera hypothesis per panorama over every camera hypothesis."""
        c = self.config
        sc = np.full(len(pano), -np.inf)
        yaw, pitch, ci = np.zeros(len(pano)), np.zeros(len(pano)), np.zeros(len(pano), int)
        for j, (g, rays) in enumerate(samples):
            s, y, p = view_scores(pano, valid, g, rays, pitches_deg, yaw_step_deg, c.bin_deg, c.elevation_deg,
                                  c.min_coverage, yaw_window)
            up = s > sc
            sc[up], yaw[up], pitch[up], ci[up] = s[up], y[up], p[up], j
        return sc, yaw, pitch, ci

    def _refine(self, pts, starts: np.ndarray, yaw0: np.ndarray, pitch0: np.ndarray, samples) -> tuple:
        """Local search around each start: the 3 x 3 ground-plane offsets ``refine_m`` apart, then (with
        ``refine_z_m``) the heights ``refine_z_m`` above and below the best (both steps halved each round; after
        the first round only the best ``refine_keep`` go on), yaws and pitches within ``refine_turn_deg`` of the
        start's, the best kept. Returns the refined positions, their scores, yaws, pitches, camera indices and
        the panoramas scored."""
        c = self.config
        g = np.array([-1.0, 0.0, 1.0])
        ground = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), -1).reshape(-1, 3)
        best = [np.asarray(starts, np.float64).copy(), np.full(len(starts), -np.inf), np.asarray(yaw0, float).copy(),
                np.asarray(pitch0, float).copy(), np.zeros(len(starts), int)]
        go = np.arange(len(starts))
        n = 0
        for r in range(c.refine_rounds):
            if r:
                go = go[np.argsort(-best[1][go], kind="stable")[:c.refine_keep]]
            stages = [ground * (c.refine_m * 0.5 ** r)]
            if c.refine_z_m > 0:
                stages.append(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]]) * (c.refine_z_m * 0.5 ** r))
            for off in stages:
                cand = best[0][go][:, None] + off[None]
                s, y, p, ci = self._local(pts, cand, best[2][go], best[3][go], samples)
                n += cand.shape[0] * cand.shape[1]
                j = s.argmax(1)
                k = np.arange(len(go))
                up = s[k, j] > best[1][go]  # the current pose stands unless an offset beats it
                for a, v in zip(best, (cand[k, j], s[k, j], y[k, j], p[k, j], ci[k, j])):
                    a[go[up]] = v[up]
        return (*best, n)

    def _local(self, pts, cand: np.ndarray, yaw0: np.ndarray, pitch0: np.ndarray, samples) -> tuple:
        """Scores ``(S, C)`` (score, yaw, pitch, camera index) of the candidate positions ``cand (S, C, 3)`` of
        each start at yaws and pitches within ``refine_turn_deg`` of the start's, from panoramas of the points
        in the start's view cone (the widest goal camera's half-diagonal plus the turn and ``cone_margin_deg``)
        or within ``refine_m`` x 4 of it."""
        from iglnav_geo.geometry.icosphere import rotation_from_pitch_yaw

        c = self.config
        half = math.radians(c.refine_turn_deg)
        steps = np.arange(-c.refine_turn_deg, c.refine_turn_deg + 1e-9, 0.5 * c.refine_turn_deg)
        diag = max(math.acos(float(np.clip(rays[:, 2].min(), -1, 1))) for _, rays in samples)
        cos_cone = math.cos(min(math.pi, diag + math.sqrt(2) * half + math.radians(c.cone_margin_deg)))
        P, C = np.asarray(pts[0], np.float64), pts[1]
        out = []
        for i in range(len(cand)):
            d = P - cand[i].mean(0)
            r = np.linalg.norm(d, axis=1)
            axis = rotation_from_pitch_yaw(pitch0[i], yaw0[i])[:, 2]
            keep = (r < 4 * c.refine_m) | (d @ axis >= cos_cone * r)
            pano, valid = panoramas(pts[0][keep], C[keep], cand[i], c)
            out.append(self._score_all(pano, valid, samples, math.degrees(pitch0[i]) + steps, c.bin_deg,
                                       (yaw0[i], half)))
        return tuple(np.stack([o[k] for o in out]) for k in range(4))
