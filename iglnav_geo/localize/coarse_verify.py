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
     under it was seen); the caller may add positions (the frustum search's candidates);
  3. panoramas: per position the nearest merged point of each (azimuth, elevation) bin of ``bin_deg`` within
     ``max_range_m`` (a z-buffered point splat): ``(P, E, A, 3)`` colours and a validity mask;
  4. scores: the photo shrunk to ``goal_width`` pixels wide, each pixel's ray rotated by every pitch of
     ``pitches_deg`` (roll 0) and every yaw ``yaw_step_deg`` apart (a shift of the panorama's azimuth), the NCC
     of the photo's colours with the panorama's at those rays, over the rays the panorama covers (none below
     ``min_coverage``: 0);
     a screening pass first (``screen_width``, ``screen_pitches_deg``, ``screen_yaw_step_deg``) over every
     position, the full pass at the best ``screen_keep``;
  5. refinement: the best ``refine`` positions (after non-maximum suppression at ``nms_radius``) get panoramas
     at the 3 x 3 ground-plane offsets ``refine_m`` apart (``refine_rounds`` rounds, halving the step), scored
     again at yaws and pitches within ``refine_turn_deg`` of the start's;
  6. output: the best poses (position, yaw, pitch), NMS in the ground plane, best first, and each lattice
     position's best score (for the BEV map).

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
    lattice_m: float = 0.7                  # lattice step in x and y, metres
    lattice_z_m: float = 0.6                # lattice step in height above the floor, metres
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
    screen_keep: int = 16
    refine: int = 6                         # the best this many positions get a local search
    refine_m: float = 0.25                  # first step of the local search, metres
    refine_rounds: int = 1                  # local search rounds (the step halves each round)
    refine_turn_deg: float = 12.0           # the local search's yaws and pitches: within this of the start's
    nms_radius: float = 0.5                 # non-maximum suppression radius in the ground plane, metres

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
            ("nms_radius", self.nms_radius >= 0, ">= 0 metres"),
        ]
        for name, ok, exp in checks:
            if not ok:
                raise ConfigError(f"coarse view option {name} is {getattr(self, name)!r}", f"view.{name}", exp)
        return self


# ------------------------------------------------------------------------------------------------ the map
def map_points(gaussians, T_align: np.ndarray, merge_m: float, min_opacity: float) -> tuple:
    """The Gaussians' centres in the aligned frame and DC colours, opacity >= ``min_opacity``, merged per
    ``merge_m`` cube: ``(points (M, 3) float32, colours (M, 3) float32 in [0, 1])``."""
    from iglnav_geo.geometry.sh import SH_C0

    def arr(v):
        return v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)

    means, sh, op = arr(gaussians.means), arr(gaussians.sh), arr(gaussians.opacities).reshape(-1)
    keep = op >= min_opacity
    if not keep.any():
        raise DataError("the map has no Gaussian to compare the goal with", "map",
                        f"Gaussians with opacity >= {min_opacity}")
    T = np.asarray(T_align, np.float64)
    P = means[keep].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    C = np.clip(0.5 + SH_C0 * sh[keep, 0].astype(np.float64), 0.0, 1.0)
    key = np.floor(P / merge_m).astype(np.int64)
    _, inv, cnt = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    n = len(cnt)
    Pm = np.stack([np.bincount(inv, P[:, k], n) for k in range(3)], 1) / cnt[:, None]
    Cm = np.stack([np.bincount(inv, C[:, k], n) for k in range(3)], 1) / cnt[:, None]
    return Pm.astype(np.float32), Cm.astype(np.float32)


def lattice_positions(embedding: dict, cfg: CoarseVerifyConfig) -> np.ndarray:
    """Free lattice positions ``(P, 3)`` (aligned frame) of the embedding's grid (step 2 of the module
    docstring)."""
    from scipy.ndimage import binary_dilation

    occ = np.asarray(embedding["counts"]) > 0
    if not occ.any():
        raise DataError("the map embedding is empty", "embedding", "a map with at least one Gaussian")
    cell, zb = float(embedding["cell_size"]), float(embedding["z_bin"])
    org = np.asarray(embedding["origin"], np.float64)
    zs = np.argwhere(occ)[:, 2]
    floor = float(np.percentile(zs, cfg.floor_percentile))
    top = float(zs.max())
    dz = cfg.lattice_z_m / zb
    layers = [int(round(floor + dz * (k + 1))) for k in range(int((top - floor) / dz) + 1)
              if floor + dz * (k + 1) <= top - 0.5 * dz]
    layers = layers or [int(round(0.5 * (floor + top)))]
    near = binary_dilation(occ, iterations=cfg.clearance_cells) if cfg.clearance_cells else occ
    below = np.maximum.accumulate(occ, axis=2)  # an occupied cell at or under each cell
    step = max(1, int(round(cfg.lattice_m / cell)))
    ii, jj = np.meshgrid(np.arange(step // 2, occ.shape[0], step), np.arange(step // 2, occ.shape[1], step),
                         indexing="ij")
    out = []
    for k in layers:
        ok = ~near[ii, jj, k] & below[ii, jj, max(k - 1, 0)]
        idx = np.stack([ii[ok], jj[ok], np.full(int(ok.sum()), k)], 1)
        out.append(org + (idx + 0.5) * np.array([cell, cell, zb]))
    return np.concatenate(out) if out else np.zeros((0, 3))


def panoramas(points: np.ndarray, colours: np.ndarray, positions: np.ndarray, cfg: CoarseVerifyConfig) -> tuple:
    """Per position the colour of the nearest point in each (elevation, azimuth) bin within ``max_range_m``:
    ``(colours (P, E, A, 3) float32, valid (P, E, A) bool)``."""
    b = math.radians(cfg.bin_deg)
    NA, NE = int(round(360.0 / cfg.bin_deg)), int(round(2 * cfg.elevation_deg / cfg.bin_deg))
    el0 = math.radians(cfg.elevation_deg)
    pano = np.zeros((len(positions), NE * NA, 3), np.float32)
    valid = np.zeros((len(positions), NE * NA), bool)
    for i, c in enumerate(np.asarray(positions, np.float32)):
        d = points - c
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        ok = (r > 1e-3) & (r < cfg.max_range_m)
        d, r = d[ok], r[ok]
        az = np.floor((np.arctan2(d[:, 1], d[:, 0]) + math.pi) / b).astype(np.int64) % NA
        el = np.floor((np.arcsin(np.clip(d[:, 2] / r, -1, 1)) + el0) / b).astype(np.int64)
        inb = (el >= 0) & (el < NE)
        key, r, col = el[inb] * NA + az[inb], r[inb], colours[ok][inb]
        near = np.full(NE * NA, np.inf, np.float32)
        np.minimum.at(near, key, r)  # a z-buffer: the nearest point of each bin wins
        win = r <= near[key]
        pano[i, key[win]] = col[win]
        valid[i, key[win]] = True
    return pano.reshape(len(positions), NE, NA, 3), valid.reshape(len(positions), NE, NA)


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
    flat = pano.reshape(P, NE * NA, 3)
    vflat = valid.reshape(P, NE * NA).astype(np.float32)
    best = np.full(P, -np.inf)
    arg_yaw, arg_pitch = np.zeros(P), np.zeros(P)
    for p in np.radians(np.asarray(pitches_deg, np.float64)):
        ra = rays @ rotation_from_pitch_yaw(p, 0.0).T
        az = np.floor((np.arctan2(ra[:, 1], ra[:, 0]) + math.pi) / b).astype(np.int64)
        el = np.floor((np.arcsin(np.clip(ra[:, 2], -1, 1)) + math.radians(elevation_deg)) / b).astype(np.int64)
        el = el.clip(0, NE - 1)
        idx = el[None, :] * NA + (az[None, :] + shifts[:, None]) % NA  # (Y, n)
        S = flat[:, idx]  # (P, Y, n, 3), zero where not covered
        w = vflat[:, idx]  # (P, Y, n)
        cnt = w.sum(2)
        m = np.maximum(cnt, 1.0)[..., None]
        sw = S.sum(2)                                    # (P, Y, 3)
        gw = np.einsum("pyn,nc->pyc", w, g)
        sg = np.einsum("pync,nc->pyc", S, g)
        ss = np.einsum("pync,pync->pyc", S, S)
        gg = np.einsum("pyn,nc->pyc", w, g * g)
        cov = (sg - sw * gw / m).sum(2)
        vs, vg = (ss - sw * sw / m).sum(2), (gg - gw * gw / m).sum(2)
        # a flat patch of either image (variance near 0 per ray) says nothing: it scores 0
        ok = (cnt >= min_coverage * n) & (vs > 1e-4 * cnt) & (vg > 1e-4 * cnt)
        ncc = np.where(ok, np.clip(cov / np.sqrt(np.maximum(vs * vg, 1e-12)), -1.0, 1.0), 0.0)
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

    def _lattice(self, embedding: dict, gaussians) -> tuple:
        key = (id(gaussians), len(gaussians), id(embedding["counts"]), np.shape(embedding["counts"]))
        hit = self._cache.get("lattice")
        if hit is not None and hit[0] == key and hit[1][0] is gaussians and hit[1][1] is embedding["counts"]:
            return hit[2]
        c = self.config
        pts = map_points(gaussians, embedding["T_align"], c.merge_m, c.min_opacity)
        pos = lattice_positions(embedding, c)
        pano = panoramas(*pts, pos, c)
        out = (pts, pos, pano)
        self._cache["lattice"] = (key, (gaussians, embedding["counts"]), out)
        return out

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
        if not len(pos):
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
        views = len(pos)
        top = nms_order(pos, sc, c.nms_radius, c.refine)
        if top:
            rp, rs, ry, rpi, rc, n = self._refine(pts, pos[top], yaw[top], pitch[top], full)
            pos, sc = np.concatenate([pos, rp]), np.concatenate([sc, rs])
            yaw, pitch, ci = np.concatenate([yaw, ry]), np.concatenate([pitch, rpi]), np.concatenate([ci, rc])
            views += n
        keep = nms_order(pos, sc, c.nms_radius, top_k)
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
        """Local search around each start: the 3 x 3 ground-plane offsets ``refine_m`` apart (halved each round),
        yaws and pitches within ``refine_turn_deg`` of the start's, the best kept. Returns the refined positions,
        their scores, yaws, pitches, camera indices and the panoramas scored."""
        c = self.config
        g = np.array([-1.0, 0.0, 1.0])
        off = np.stack(np.meshgrid(g, g, [0.0], indexing="ij"), -1).reshape(-1, 3)
        cur = np.asarray(starts, np.float64)
        best = None
        n = 0
        half = math.radians(c.refine_turn_deg)
        steps = np.arange(-c.refine_turn_deg, c.refine_turn_deg + 1e-9, 0.5 * c.refine_turn_deg)
        for r in range(c.refine_rounds):
            cand = (cur[:, None] + off[None] * (c.refine_m * 0.5 ** r)).reshape(len(cur), len(off), 3)
            out = []
            for i in range(len(cur)):
                pitches = math.degrees(pitch0[i]) + steps
                pano, valid = panoramas(*pts, cand[i], c)
                out.append(self._score_all(pano, valid, samples, pitches, c.bin_deg, (yaw0[i], half)))
            n += cand.shape[0] * cand.shape[1]
            s, y, p, ci = (np.stack([o[k] for o in out]) for k in range(4))
            j = s.argmax(1)
            k = np.arange(len(cur))
            cur, yaw0, pitch0 = cand[k, j], y[k, j], p[k, j]
            best = (cur, s[k, j], yaw0, pitch0, ci[k, j])
        return (*best, n)
