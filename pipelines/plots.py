"""Pictures next to the JSON: map previews, trajectories against ground truth, error CDFs.

Every function writes one PNG atomically (temporary name, then rename) and returns its path. The map preview needs
only numpy and OpenCV; the charts use matplotlib (Agg backend, imported on use). World z is up everywhere; top views
look down -z with +x to the right and +y up.

    >>> map_preview(gmap.gaussians(), "m/preview.png", trajectory=positions)
    >>> trajectory_plot("traj.png", est_xyz, gt_xyz, errors_m=per_frame_error)
    >>> cdf_plot("R.cdf.png", {"ours": errors_cm, "baseline": base_cm}, "translation error (cm)")
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Optional, Sequence, Union

import numpy as np

PathLike = Union[str, Path]


def _write_png(path: PathLike, bgr: np.ndarray) -> Path:
    import cv2

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.png")
    if not cv2.imwrite(str(tmp), bgr):
        raise OSError(f"could not write {path}")
    os.replace(tmp, path)
    return path


def _save_figure(fig, path: PathLike) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


# --------------------------------------------------------------------------------------------- map preview
def topdown_image(means: np.ndarray, rgb: np.ndarray, *, px_m: Optional[float] = None, max_side: int = 1000,
                  ceiling_cut_m: float = 1.9, radius_px: int = 0) -> tuple[np.ndarray, dict]:
    """An orthographic top view of coloured points: each pixel shows the highest point under the ceiling cut.

    means (N, 3) world points, rgb (N, 3) in [0, 1]. When the points span more than ``ceiling_cut_m`` + 0.3 m in
    height, those higher than the 2nd height percentile + ``ceiling_cut_m`` are left out (so a mapped ceiling does
    not hide the room). Each point covers a disc of ``radius_px`` pixels. Returns the RGB uint8 image (rows = +y from the top) and its geometry
    ``{"origin_xy": (x0, y1), "px_m": size, "ceiling_cut_z": z | None}``.
    """
    import cv2

    p = np.asarray(means, np.float64).reshape(-1, 3)
    c = np.clip(np.asarray(rgb, np.float64).reshape(-1, 3), 0, 1)
    if len(p) == 0:
        return np.full((64, 64, 3), 255, np.uint8), {"origin_xy": (0.0, 0.0), "px_m": 1.0, "ceiling_cut_z": None}
    z = p[:, 2]
    z_lo, z_hi = np.percentile(z, 2), np.percentile(z, 99.5)
    cut = None
    if z_hi - z_lo > ceiling_cut_m + 0.3:
        cut = float(z_lo + ceiling_cut_m)
        keep = z <= cut
        p, c, z = p[keep], c[keep], z[keep]
    lo, hi = np.percentile(p[:, :2], 0.5, axis=0), np.percentile(p[:, :2], 99.5, axis=0)
    extent = np.maximum(hi - lo, 1e-3)
    if px_m is None:
        px_m = float(max(extent.max() / max_side, 0.01))
    w, h = (np.ceil(extent / px_m).astype(int) + 1).tolist()
    col = np.floor((p[:, 0] - lo[0]) / px_m).astype(int)
    row = np.floor((hi[1] - p[:, 1]) / px_m).astype(int)
    if radius_px > 0:
        r = int(radius_px)
        dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
        disc = (dx ** 2 + dy ** 2) <= r * r + r
        dx, dy = dx[disc], dy[disc]
        col = (col[:, None] + dx[None]).reshape(-1)
        row = (row[:, None] + dy[None]).reshape(-1)
        z, c = np.repeat(z, len(dx)), np.repeat(c, len(dx), axis=0)
    ok = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    col, row, z, c = col[ok], row[ok], z[ok], c[ok]
    flat = row * w + col
    order = np.lexsort((z, flat))                      # by pixel, then height: the last of each pixel is highest
    flat, c = flat[order], c[order]
    last = np.r_[flat[1:] != flat[:-1], True]
    img = np.full((h * w, 3), 1.0)
    img[flat[last]] = c[last]
    img = (img.reshape(h, w, 3) * 255).astype(np.uint8)
    filled = np.zeros(h * w, np.uint8)
    filled[flat[last]] = 255
    filled = filled.reshape(h, w)
    # close one-pixel holes between points: dilate the colours into empty pixels only
    grown = cv2.dilate(img, np.ones((3, 3), np.uint8))
    ring = (cv2.dilate(filled, np.ones((3, 3), np.uint8)) > 0) & (filled == 0)
    img[ring] = np.minimum(img, grown)[ring]
    return img, {"origin_xy": (float(lo[0]), float(hi[1])), "px_m": px_m, "ceiling_cut_z": cut}


def map_preview(gaussians, path: PathLike, trajectory: Optional[np.ndarray] = None, min_opacity: float = 0.3,
                max_side: int = 1000, spacing_m: Optional[float] = None) -> Path:
    """``iglnav map``'s top-down preview: the Gaussians' colours seen from above, the camera path in orange,
    a 1 m scale bar. ``spacing_m``: the map's voxel size (Gaussians are drawn as discs that close that gap;
    default: their median largest scale)."""
    import cv2

    from iglnav_geo.gaussians.types import sh0_to_rgb

    g = gaussians.numpy()
    op = np.asarray(g.opacities).reshape(-1)
    keep = op >= min_opacity
    means, rgb = np.asarray(g.means)[keep], np.asarray(sh0_to_rgb(g.sh[keep, 0]))
    if len(means) > 400_000:  # a preview: a seeded subsample is enough
        pick = np.random.default_rng(0).choice(len(means), 400_000, replace=False)
        means, rgb, keep_scales = means[pick], rgb[pick], np.asarray(g.scales)[keep][pick]
    else:
        keep_scales = np.asarray(g.scales)[keep]
    # about 700 pixels across; each Gaussian a disc of its footprint (so surfaces close), at most 4 pixels
    extent = float(np.ptp(means[:, :2], axis=0).max()) if len(means) else 1.0
    px_m = max(extent / 700, extent / max_side, 1e-3)
    if spacing_m is None:
        spacing_m = float(np.median(keep_scales.max(axis=1))) if len(keep_scales) else px_m
    radius = int(np.clip(np.ceil(0.75 * spacing_m / px_m), 0, 5))
    img, geo = topdown_image(means, rgb, px_m=px_m, max_side=max_side, radius_px=radius)
    bgr = np.ascontiguousarray(img[..., ::-1])
    px, (x0, y1) = geo["px_m"], geo["origin_xy"]
    if trajectory is not None and len(trajectory) >= 2:
        t = np.asarray(trajectory, np.float64).reshape(-1, 3)
        pts = np.stack([(t[:, 0] - x0) / px, (y1 - t[:, 1]) / px], 1).round().astype(np.int32)
        cv2.polylines(bgr, [pts.reshape(-1, 1, 2)], False, (20, 140, 245), 2, cv2.LINE_AA)
        cv2.circle(bgr, tuple(int(v) for v in pts[0]), 5, (60, 160, 60), -1, cv2.LINE_AA)
    bar = int(round(1.0 / px))
    h = bgr.shape[0]
    if 8 < bar < bgr.shape[1] - 20:
        cv2.line(bgr, (10, h - 12), (10 + bar, h - 12), (0, 0, 0), 3)
        cv2.putText(bgr, "1 m", (10, h - 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return _write_png(path, bgr)


# --------------------------------------------------------------------------------------------- trajectories
def trajectory_plot(path: PathLike, est_xyz: np.ndarray, gt_xyz: Optional[np.ndarray] = None,
                    errors_m: Optional[np.ndarray] = None, times: Optional[np.ndarray] = None,
                    title: str = "trajectory", flags: Optional[Sequence[str]] = None) -> Path:
    """Top view of the estimated path (and the ground truth, already aligned), and, with ``errors_m``, the
    position error over time beside it. ``flags`` (per frame: ok / degraded / lost) colour the error curve."""
    plt = _pyplot()
    est = np.asarray(est_xyz, np.float64).reshape(-1, 3)
    panels = 2 if errors_m is not None else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.4), squeeze=False)
    ax = axes[0, 0]
    if gt_xyz is not None:
        gt = np.asarray(gt_xyz, np.float64).reshape(-1, 3)
        ax.plot(gt[:, 0], gt[:, 1], color="0.25", lw=1.6, label="ground truth")
    ax.plot(est[:, 0], est[:, 1], color="tab:orange", lw=1.3, label="estimate")
    ax.plot(est[:1, 0], est[:1, 1], "o", color="tab:green", ms=5, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{title}: top view")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if errors_m is not None:
        e = 100.0 * np.asarray(errors_m, np.float64).reshape(-1)
        t = np.arange(len(e)) if times is None else np.asarray(times, np.float64) - float(times[0])
        ax = axes[0, 1]
        ax.plot(t, e, color="tab:blue", lw=1.0)
        if flags is not None:
            f = np.asarray(list(flags))
            for name, colour in (("degraded", "tab:orange"), ("lost", "tab:red")):
                m = f == name
                if m.any():
                    ax.scatter(t[m], e[m], s=10, color=colour, label=name, zorder=3)
            if ((f == "degraded") | (f == "lost")).any():
                ax.legend(fontsize=8)
        ax.set_xlabel("time (s)" if times is not None else "frame")
        ax.set_ylabel("position error (cm)")
        ax.set_title(f"error over time (RMSE {np.sqrt(np.mean(e ** 2)):.2f} cm)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save_figure(fig, path)


# --------------------------------------------------------------------------------------------- CDFs
def cdf_plot(path: PathLike, panels: Sequence[tuple[str, Mapping[str, Sequence[float]], Sequence[float]]],
             title: str = "") -> Path:
    """One panel per ``(x label, {series name: values}, thresholds)``: the empirical CDF of each series (non-finite
    values, e.g. failures, count as never reached), thresholds drawn as dashed lines."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.8 * len(panels), 3.8), squeeze=False)
    for ax, (xlabel, series, thresholds) in zip(axes[0], panels):
        xmax = 0.0
        for name, values in series.items():
            v = np.asarray([x for x in values if x is not None], np.float64)
            n = len(v)
            if n == 0:
                continue
            fin = np.sort(v[np.isfinite(v)])
            if len(fin):
                xmax = max(xmax, float(np.percentile(fin, 95)) * 1.3)
                y = np.arange(1, len(fin) + 1) / n
                ax.step(np.r_[0.0, fin], np.r_[0.0, y], where="post", label=f"{name} (n={n})")
        for t in thresholds:
            ax.axvline(t, color="0.4", ls="--", lw=0.8)
        if xmax > 0:
            ax.set_xlim(0, max(xmax, max(thresholds, default=0) * 1.2))
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of goals")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save_figure(fig, path)


def localization_plots(result: Mapping, path: PathLike) -> Optional[Path]:
    """The error CDFs of an ``eval-localization`` result (coarse: position and direction error, top-1 and top-5;
    fine/full: translation and rotation error, ours and the baseline). None when it has no goals."""
    goals = list(result.get("goals") or [])
    if not goals:
        return None
    stage = (result.get("info") or {}).get("stage") or ("fine" if "translation_cm" in goals[0] else "coarse")

    def col(key, sub=None):
        out = []
        for g in goals:
            d = g.get(sub) if sub else g
            v = (d or {}).get(key)
            out.append(float("inf") if v is None else float(v))
        return out

    if "translation_cm" in goals[0]:
        base = any((g.get("baseline") or {}).get("translation_cm") is not None for g in goals)
        panels = [("translation error (cm)", {"ours": col("translation_cm"),
                                              **({"baseline": col("translation_cm", "baseline")} if base else {})},
                   (2.0, 5.0)),
                  ("rotation error (deg)", {"ours": col("rotation_deg"),
                                            **({"baseline": col("rotation_deg", "baseline")} if base else {})},
                   (2.0, 5.0))]
    else:
        pos = {"top-1": col("position_error_m")}
        if any(g.get("top5_position_error_m") is not None for g in goals):
            pos["top-5 (best of)"] = col("top5_position_error_m")
        panels = [("position error (m)", pos, (1.0,)),
                  ("viewing direction error (deg)", {"top-1": col("direction_error_deg")}, (30.0,))]
    return cdf_plot(path, panels, title=f"eval-localization, stage {stage}: {len(goals)} goals")


def odometry_plot(path: PathLike, poses: np.ndarray, gt_poses: Optional[np.ndarray] = None,
                  times: Optional[np.ndarray] = None, flags: Optional[Sequence[str]] = None,
                  title: str = "odometry") -> Path:
    """``iglnav odometry``'s picture: the path from above against the ground truth (SE(3)-aligned, as the ATE
    is), and the per-frame position error over time coloured by the tracking health; the path alone without
    ground truth."""
    from iglnav_geo.odometry.traj_metrics import align_trajectory, ate_errors

    est = np.asarray(poses, np.float64)
    if gt_poses is None:
        return trajectory_plot(path, est[:, :3, 3], times=times, title=title)
    gt = np.asarray(gt_poses, np.float64)
    aligned = align_trajectory(est, gt)
    return trajectory_plot(path, aligned[:, :3, 3], gt[:, :3, 3], errors_m=ate_errors(est, gt), times=times,
                           title=title, flags=flags)
