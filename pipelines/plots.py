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


def write_png(path: PathLike, bgr: np.ndarray) -> Path:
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
                  ceiling_cut_m: float = 1.9, radius_px: int = 0, include_xy: Optional[np.ndarray] = None,
                  margin_m: float = 0.0) -> tuple[np.ndarray, dict]:
    """An orthographic top view of coloured points: each pixel shows the highest point under the ceiling cut.

    means (N, 3) world points, rgb (N, 3) in [0, 1]. When the points span more than ``ceiling_cut_m`` + 0.3 m in
    height, those higher than the 2nd height percentile + ``ceiling_cut_m`` are left out (so a mapped ceiling does
    not hide the room). Each point covers a disc of ``radius_px`` pixels. The extent is the points' (0.5 to 99.5
    percentile), grown to hold every ``include_xy`` (M, 2) point (a camera path) and ``margin_m`` on each side.
    Returns the RGB uint8 image (rows = +y from the top) and its geometry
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
    if include_xy is not None and len(include_xy):
        inc = np.asarray(include_xy, np.float64).reshape(-1, 2)
        lo, hi = np.minimum(lo, inc.min(axis=0)), np.maximum(hi, inc.max(axis=0))
    lo, hi = lo - margin_m, hi + margin_m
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


def gravity_up(means: Optional[np.ndarray] = None, quats: Optional[np.ndarray] = None,
               scales: Optional[np.ndarray] = None, weights: Optional[np.ndarray] = None,
               cam_poses: Optional[np.ndarray] = None, cone_deg: float = 30.0, min_flat: int = 200
               ) -> tuple[np.ndarray, str]:
    """The map's estimated up direction (unit 3-vector) and how it was found.

    The prior is the mean camera up vector (``-y`` of each camera-to-world pose, OpenCV axes: people and robots hold
    cameras roughly upright); without poses, world +z. It is refined by the dominant normal of the flat Gaussians
    (smallest scale under half the middle one; normal = the axis of the smallest scale) within ``cone_deg`` of the
    prior: floor, tables and ceiling share the gravity normal, walls lie outside the cone. Returns
    ``(up, "floor normal" | "camera up" | "world z")``."""
    up, how = np.array([0.0, 0.0, 1.0]), "world z"
    if cam_poses is not None and len(cam_poses):
        R = np.asarray(cam_poses, np.float64).reshape(-1, 4, 4)[:, :3, :3]
        m = -R[:, :, 1].mean(axis=0)
        if np.linalg.norm(m) > 1e-6:
            up, how = m / np.linalg.norm(m), "camera up"
    if quats is None or scales is None or len(quats) < min_flat:
        return up, how
    from iglnav_geo.geometry.se3 import quat_wxyz_to_rot

    s = np.asarray(scales, np.float64).reshape(-1, 3)
    srt = np.sort(s, axis=1)
    flat = srt[:, 0] < 0.5 * srt[:, 1]
    if flat.sum() < min_flat:
        return up, how
    Rg = quat_wxyz_to_rot(np.asarray(quats, np.float64).reshape(-1, 4)[flat])
    n = np.take_along_axis(Rg, np.argmin(s[flat], axis=1)[:, None, None].repeat(3, 1), axis=2)[..., 0]
    n = n * np.sign(n @ up)[:, None]
    near = (n @ up) > np.cos(np.radians(cone_deg))
    if near.sum() < min_flat:
        return up, how
    w = np.ones(len(n)) if weights is None else np.asarray(weights, np.float64).reshape(-1)[flat]
    for _ in range(3):  # re-centre the cone on the estimate: the floor's normal, not the prior's tilt
        m = (n[near] * w[near, None]).sum(axis=0)
        up = m / np.linalg.norm(m)
        near = (n @ up) > np.cos(np.radians(cone_deg / 2))
        if near.sum() < min_flat:
            break
    return up, "floor normal"


def rotation_to_z(up: np.ndarray) -> np.ndarray:
    """The shortest rotation taking the unit vector ``up`` onto +z (3x3); a half turn about x for -z."""
    u = np.asarray(up, np.float64) / np.linalg.norm(up)
    v = np.cross(u, [0.0, 0.0, 1.0])
    c, s = float(u[2]), float(np.linalg.norm(v))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def map_preview(gaussians, path: PathLike, trajectory: Optional[np.ndarray] = None, min_opacity: float = 0.3,
                max_side: int = 1000, spacing_m: Optional[float] = None, cam_poses: Optional[np.ndarray] = None,
                up: Optional[np.ndarray] = None) -> Path:
    """``iglnav map``'s top-down preview: the Gaussians' colours seen from above, the camera path in orange
    (start green), a 1 m scale bar and a key. "Above" is the map's estimated gravity (:func:`gravity_up` from
    the Gaussians and ``cam_poses``, camera-to-world 4x4; or ``up`` when given), so a map in a camera's frame
    (7-Scenes, TUM) is seen from the ceiling, not from the side. The picture always holds the whole camera path.
    ``spacing_m``: the map's voxel size (Gaussians are drawn as discs that close that gap; default: their median
    largest scale)."""
    import cv2

    from iglnav_geo.gaussians.types import sh0_to_rgb

    g = gaussians.numpy()
    op = np.asarray(g.opacities).reshape(-1)
    keep = op >= min_opacity
    means, rgb = np.asarray(g.means)[keep], np.asarray(sh0_to_rgb(g.sh[keep, 0]))
    scales, quats, ops = np.asarray(g.scales)[keep], np.asarray(g.quats)[keep], op[keep]
    if len(means) > 400_000:  # a preview: a seeded subsample is enough
        pick = np.random.default_rng(0).choice(len(means), 400_000, replace=False)
        means, rgb, scales, quats, ops = means[pick], rgb[pick], scales[pick], quats[pick], ops[pick]
    if trajectory is None and cam_poses is not None:
        trajectory = np.asarray(cam_poses)[:, :3, 3]
    how = "given"
    if up is None:
        up, how = gravity_up(means, quats, scales, ops, cam_poses)
    R = rotation_to_z(up)
    means = np.asarray(means, np.float64) @ R.T
    t = None if trajectory is None or len(trajectory) == 0 else np.asarray(trajectory, np.float64).reshape(-1, 3) @ R.T
    # about 700 pixels across; each Gaussian a disc of its footprint (so surfaces close), at most 4 pixels
    xy_all = means[:, :2] if t is None else np.concatenate([means[:, :2], t[:, :2]])
    extent = float(np.ptp(xy_all, axis=0).max()) if len(xy_all) else 1.0
    px_m = max(extent / 700, extent / max_side, 1e-3)
    if spacing_m is None:
        spacing_m = float(np.median(scales.max(axis=1))) if len(scales) else px_m
    radius = int(np.clip(np.ceil(0.75 * spacing_m / px_m), 0, 5))
    img, geo = topdown_image(means, rgb, px_m=px_m, max_side=max_side, radius_px=radius,
                             include_xy=None if t is None else t[:, :2], margin_m=12 * px_m)
    img = np.concatenate([img, np.full((34, img.shape[1], 3), 255, np.uint8)], 0)  # the key's strip
    bgr = np.ascontiguousarray(img[..., ::-1])
    px, (x0, y1) = geo["px_m"], geo["origin_xy"]
    if t is not None and len(t) >= 1:
        pts = np.stack([(t[:, 0] - x0) / px, (y1 - t[:, 1]) / px], 1).round().astype(np.int32)
        if len(pts) >= 2:
            cv2.polylines(bgr, [pts.reshape(-1, 1, 2)], False, (20, 140, 245), 2, cv2.LINE_AA)
        cv2.circle(bgr, tuple(int(v) for v in pts[0]), 5, (60, 160, 60), -1, cv2.LINE_AA)
    h, w = bgr.shape[:2]
    font, ink = cv2.FONT_HERSHEY_SIMPLEX, (30, 30, 30)
    bar = int(round(1.0 / px))
    x = 10
    if 8 < bar < w - 200:
        cv2.line(bgr, (x, h - 12), (x + bar, h - 12), ink, 3)
        for xe in (x, x + bar):
            cv2.line(bgr, (xe, h - 17), (xe, h - 7), ink, 1)
        cv2.putText(bgr, "1 m", (x + bar + 6, h - 8), font, 0.45, ink, 1, cv2.LINE_AA)
        x += bar + 40
    key = [((20, 140, 245), "camera path"), ((60, 160, 60), "start")]
    for colour, name in key:
        cv2.rectangle(bgr, (x, h - 20), (x + 12, h - 8), colour, -1)
        cv2.putText(bgr, name, (x + 16, h - 9), font, 0.45, ink, 1, cv2.LINE_AA)
        x += 16 + cv2.getTextSize(name, font, 0.45, 1)[0][0] + 14
    note = f"top view, up = {how}" + (" (ceiling cut)" if geo["ceiling_cut_z"] is not None else "")
    if x + cv2.getTextSize(note, font, 0.4, 1)[0][0] < w:
        cv2.putText(bgr, note, (x, h - 9), font, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    return write_png(path, bgr)


# --------------------------------------------------------------------------------------------- pose pictures
def _fit_text(text: str, width: int, scale: float) -> str:
    import cv2

    while len(text) > 4 and cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] > width:
        text = text[:-5] + "..."
    return text


def labelled_pair(pic: np.ndarray, left: str, right: str, lines: Sequence[str] = (),
                  split: Optional[int] = None) -> np.ndarray:
    """``pic`` (RGB uint8: two images side by side, the right one starting at column ``split``, default half the
    width) with a white strip above: ``left`` over the left image, ``right`` over the right one, then ``lines``
    (the pose found, the error) across the whole width. Returns the new RGB image."""
    import cv2

    pic = np.asarray(pic, np.uint8)
    h, w = pic.shape[:2]
    split = w // 2 if split is None else int(split)
    scale = float(np.clip(w / 1100, 0.4, 0.6))
    step = int(round(34 * scale)) + 4
    strip = np.full((step * (1 + len(lines)) + 6, w, 3), 255, np.uint8)
    font, ink = cv2.FONT_HERSHEY_SIMPLEX, (20, 20, 20)
    cv2.putText(strip, _fit_text(left, split - 8, scale), (4, step - 4), font, scale, ink, 1, cv2.LINE_AA)
    cv2.putText(strip, _fit_text(right, w - split - 8, scale), (split + 4, step - 4), font, scale, ink, 1,
                cv2.LINE_AA)
    for k, line in enumerate(lines):
        cv2.putText(strip, _fit_text(line, w - 8, scale), (4, step * (k + 2) - 4), font, scale, (60, 60, 60), 1,
                    cv2.LINE_AA)
    cv2.line(strip, (split, 0), (split, step), (200, 200, 200), 1)
    return np.ascontiguousarray(np.concatenate([strip, pic], 0))


def pose_text(T: Optional[np.ndarray], frame: str = "map frame") -> str:
    """``camera at (x, y, z) m, looking along (dx, dy, dz) [frame]`` for a camera-to-world 4x4; "no pose" for None."""
    if T is None:
        return "no pose"
    T = np.asarray(T, np.float64)
    p, d = T[:3, 3], T[:3, 2]
    return (f"camera at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, looking along ({d[0]:.2f}, {d[1]:.2f}, {d[2]:.2f}), "
            f"{frame}")


def pose_error_text(T_est: Optional[np.ndarray], T_true: Optional[np.ndarray]) -> Optional[str]:
    """``error vs ground truth: 1.23 cm, 0.45 deg`` (camera centre distance, geodesic rotation angle); None
    without ground truth, "no estimate" without an estimate."""
    if T_true is None:
        return None
    if T_est is None:
        return "error vs ground truth: no estimate"
    A, B = np.asarray(T_est, np.float64), np.asarray(T_true, np.float64)
    dt = float(np.linalg.norm(A[:3, 3] - B[:3, 3]))
    c = float(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1))
    return f"error vs ground truth: {100 * dt:.2f} cm, {np.degrees(np.arccos(c)):.2f} deg"


def pose_picture(pic: np.ndarray, result: Mapping, T_true: Optional[np.ndarray] = None) -> np.ndarray:
    """``iglnav localize``'s ``pose.png``: the goal photo | the render from the map at the pose found (with the
    inlier matches, as ``localize_goal.match_picture`` draws them), labelled, with the status, the pose found
    (map frame), the confidence and, given ``T_true``, the error. When the result is not localized, the render is
    at the last attempt's (rejected) estimate, and the picture says so."""
    T = result.get("T_world_cam")
    status = result.get("status", "?")
    ok = status == "localized"
    head = f"{status}" + (f", confidence {float(result['confidence']):.2f}" if result.get("confidence") is not None
                          else "") + (f": {result.get('reason')}" if not ok and result.get("reason") else "")
    lines = [head, pose_text(T) if ok else ("rejected estimate: " + pose_text(T) if T is not None else "no pose")]
    err = pose_error_text(T, T_true)
    if err:
        lines.append(err if ok or T is None else err.replace("error vs", "error of the rejected estimate vs"))
    right = ("render from the map at the pose found" if ok else "render at the rejected estimate") + \
        ", inlier matches as lines"
    return labelled_pair(pic, f"goal photo {result.get('goal') or ''}".strip(), right, lines)


def label_goal_picture(path: Optional[PathLike], row: Mapping) -> Optional[Path]:
    """Labels ``eval-localization``'s ``R.goals/NAME.png`` in place (goal photo | 6 px gap | render at the estimate,
    as ``eval_localization.goal_picture`` writes it): which half is which, the status, the pose found and the error
    against the ground truth (the row's ``translation_cm`` / ``rotation_deg``, else ``position_error_m`` /
    ``direction_error_deg``). Returns the path; None when there is no picture."""
    import cv2

    if path is None or not Path(path).is_file():
        return None
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    pic = bgr[..., ::-1]
    T = row.get("T_world_cam")
    status = row.get("status") or ("localized" if T is not None else "not_localized")
    lines = [f"{row.get('name', '')}: {status}" + (f", confidence {float(row['confidence']):.2f}"
                                                   if row.get("confidence") is not None else ""),
             pose_text(T)]
    t_cm, r_deg = row.get("translation_cm"), row.get("rotation_deg")
    if t_cm is not None and r_deg is not None and np.isfinite(t_cm):
        lines.append(f"error vs ground truth: {float(t_cm):.2f} cm, {float(r_deg):.2f} deg")
    elif row.get("position_error_m") is not None and T is not None and np.isfinite(row["position_error_m"]):
        lines.append(f"error vs ground truth: {100 * float(row['position_error_m']):.1f} cm, viewing direction "
                     f"{float(row.get('direction_error_deg') or 0.0):.1f} deg")
    else:
        lines.append(pose_error_text(T, row.get("T_true")) or "error vs ground truth: no estimate")
    out = labelled_pair(pic, "goal photo", "render from the map at the pose found" if T is not None
                        else "no pose found", lines, split=(pic.shape[1] + 6) // 2)
    return write_png(path, np.ascontiguousarray(out[..., ::-1]))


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
def cdf_axis_limit(series: Mapping[str, Sequence[float]], thresholds: Sequence[float] = (),
                   percentile: float = 95.0, cap: Optional[float] = None) -> Optional[float]:
    """The x limit of a CDF panel: 1.2 x the ``percentile`` of each series' finite values (the largest over the
    series), at least 1.5 x the largest threshold, at most ``cap`` (default 4 x the largest threshold). One far
    outlier (a baseline's 1 m miss on a centimetre axis) then stays outside, marked, instead of squeezing every
    curve into the left edge. None when no series has a finite value."""
    top = []
    for values in series.values():
        v = np.asarray([x for x in values if x is not None], np.float64)
        v = v[np.isfinite(v)]
        if len(v):
            top.append(float(np.percentile(v, percentile)))
    if not top:
        return None
    thr = max(thresholds, default=0.0)
    lim = 1.2 * max(top)
    if thr > 0:
        lim = max(lim, 1.5 * thr)
        lim = min(lim, cap if cap is not None else 4.0 * thr)
    elif cap is not None:
        lim = min(lim, cap)
    return lim if lim > 0 else None


def cdf_figure(panels: Sequence[tuple], title: str = ""):
    """The figure of :func:`cdf_plot` (matplotlib ``Figure``; the caller closes it). A panel is
    ``(x label, {series name: values}, thresholds)`` or ``(..., thresholds, x cap)``. The x axis ends at
    :func:`cdf_axis_limit`; values beyond it are counted in the legend ("k beyond X") and drawn as a right-pointing
    triangle at the axis end, at the height the curve leaves the axis; failures (non-finite) are counted too."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.8 * len(panels), 3.8), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        xlabel, series, thresholds = panel[0], panel[1], panel[2]
        cap = panel[3] if len(panel) > 3 else None
        lim = cdf_axis_limit(series, thresholds, cap=cap)
        for name, values in series.items():
            v = np.asarray([x for x in values if x is not None], np.float64)
            n = len(v)
            if n == 0:
                continue
            fin = np.sort(v[np.isfinite(v)])
            failed = n - len(fin)
            beyond = int((fin > lim).sum()) if lim is not None else 0
            label = f"{name} (n={n}"
            if beyond:
                label += f"; {beyond} beyond {lim:.3g}"
            if failed:
                label += f"; {failed} failed"
            label += ")"
            if len(fin):
                y = np.arange(1, len(fin) + 1) / n
                (line,) = ax.step(np.r_[0.0, fin], np.r_[0.0, y], where="post", label=label)
                if beyond:
                    at = float((len(fin) - beyond) / n)
                    ax.plot([lim], [at], marker=">", ms=8, color=line.get_color(), clip_on=False, zorder=4,
                            linestyle="none")
            else:
                ax.plot([], [], label=label)
        for t in thresholds:
            ax.axvline(t, color="0.4", ls="--", lw=0.8)
        if lim is not None:
            ax.set_xlim(0, lim)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("fraction of goals")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def cdf_plot(path: PathLike, panels: Sequence[tuple], title: str = "") -> Path:
    """One panel per ``(x label, {series name: values}, thresholds[, x cap])``: the empirical CDF of each series
    (non-finite values, e.g. failures, count as never reached), thresholds drawn as dashed lines, the axis clipped
    as :func:`cdf_figure` says with the values beyond it marked."""
    return _save_figure(cdf_figure(panels, title), path)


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
                   (2.0, 5.0), 20.0),
                  ("rotation error (deg)", {"ours": col("rotation_deg"),
                                            **({"baseline": col("rotation_deg", "baseline")} if base else {})},
                   (2.0, 5.0), 10.0)]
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


# --------------------------------------------------------------------------------------------- episode pictures
EPISODE_COLOURS = {  # RGB
    "navigable": (235, 235, 235), "obstacle": (70, 70, 70), "agent map: explored": (225, 225, 225),
    "agent map: occupied": (60, 60, 60), "frontier": (0, 200, 220), "coarse activation S_a": (255, 0, 0),
    "agent path": (245, 140, 20), "start": (40, 170, 60), "goal (true), arrow: its view": (220, 40, 40),
    "goal estimated by the agent": (200, 0, 200),
}


def odometry_to_world(agent, trajectory) -> Optional[np.ndarray]:
    """``T_world_odom`` (4x4) when ``agent`` ran on frames without a pose (``agent_pose`` none) and so keeps its map
    and goal in its own odometry frame; None when its frame is the world's. The odometry frame is the first camera
    put upright (``agent._T0``, the camera-to-odometry pose it gives its first frame); the episode's true first
    camera is ``trajectory[0]`` at the protocol's camera height, so ``T_world_odom = T_world_cam0 @ inv(T0)``."""
    T0 = getattr(agent, "_T0", None)
    if T0 is None or getattr(agent, "_tracker", None) is None or not trajectory:
        return None
    from iglnav_geo.sim.motion import camera_pose

    s0 = trajectory[0]
    T_w_c0 = camera_pose(np.asarray(s0.position, np.float64), float(s0.yaw), agent.protocol.camera_height_m)
    return T_w_c0 @ np.linalg.inv(np.asarray(T0, np.float64))


def episode_bev(grid, trajectory, episode, agent, est_T=None, scale: int = 4,
                T_world_odom: Union[str, np.ndarray, None] = "auto") -> tuple[np.ndarray, list]:
    """``((H, W, 3) uint8, layers)``: the top view (north up) of an episode at this moment, in the WORLD frame:
    the simulator's grid, the agent's own BEV map (explored light, occupied dark) when it has one, its frontiers
    cyan, its last coarse activation S_a in red tones, the path orange, the start green, the true goal red with its
    viewing direction, the goal the agent estimated magenta. An agent in its own odometry frame (``T_world_odom``:
    "auto" = :func:`odometry_to_world`) has its map and goal moved into the world by the true start pose, so they
    sit over the plan. ``layers``: the names (keys of :data:`EPISODE_COLOURS`) of what was drawn, for legends and
    captions."""
    import cv2

    from iglnav_geo.pipelines.episodes import topdown_image

    if isinstance(T_world_odom, str):
        T_world_odom = odometry_to_world(agent, trajectory)
    T_odom_world = None if T_world_odom is None else np.linalg.inv(np.asarray(T_world_odom, np.float64))
    img = topdown_image(grid, trajectory=trajectory, start=episode.start_position, goal=episode.goal_position,
                        goal_T_world_cam=None if episode.goal_camera is None else episode.goal_camera.T_world_cam,
                        scale=scale)[::-1].copy()
    layers = ["navigable", "obstacle"]
    H, W = grid.shape
    jj, ii = np.meshgrid(np.arange(W), np.arange(H))
    xy_world = np.stack([grid.origin[0] + jj * grid.cell, grid.origin[1] + ii * grid.cell], -1)
    if T_odom_world is not None:  # the grid cells' centres in the agent's frame
        xy_agent = xy_world @ T_odom_world[:2, :2].T + T_odom_world[:2, 3]
    else:
        xy_agent = xy_world

    def px(xy):  # world XY (N, 2) -> pixel (col, row) in the un-flipped image
        f = (np.asarray(xy, float)[..., :2] - grid.origin) / grid.cell
        return np.round(f * scale + scale / 2).astype(np.int32)

    nav = getattr(agent, "navigator", None)
    occ = getattr(nav, "occ", None)
    if occ is not None and getattr(occ, "origin", None) is not None:
        oc = occ.world_to_cell(xy_agent)
        ok = occ.inside(oc)
        oc = np.clip(oc, 0, occ.n - 1)
        exp = ok & occ.explored[oc[..., 0], oc[..., 1]]
        occd = ok & occ.occupied[oc[..., 0], oc[..., 1]]
        layer = np.full((H, W, 3), 255, np.uint8)
        layer[exp] = EPISODE_COLOURS["agent map: explored"]
        layer[occd] = EPISODE_COLOURS["agent map: occupied"]
        from iglnav_geo.navigate.frontiers import frontier_mask

        fm = ok & frontier_mask(occ.explored, occ.occupied)[oc[..., 0], oc[..., 1]]
        layer[fm] = EPISODE_COLOURS["frontier"]
        big = np.repeat(np.repeat(layer, scale, 0), scale, 1)
        img = cv2.addWeighted(img, 0.45, big, 0.55, 0)
        layers += ["agent map: explored", "agent map: occupied"] + (["frontier"] if fm.any() else [])
    heat = getattr(agent, "last_bev_score", None)
    if heat is not None:
        sa, origin, cell = heat
        a = np.floor((xy_agent - np.asarray(origin)[:2]) / cell).astype(np.int64)
        ok = (a[..., 0] >= 0) & (a[..., 0] < sa.shape[0]) & (a[..., 1] >= 0) & (a[..., 1] < sa.shape[1])
        v = np.zeros((H, W))
        v[ok] = sa[a[ok][:, 0], a[ok][:, 1]]
        v = np.nan_to_num(v)
        if v.max() > v.min():
            v = (v - v.min()) / (v.max() - v.min())
            v = np.repeat(np.repeat(v, scale, 0), scale, 1)[..., None]
            img = (img * (1 - 0.6 * v) + np.array(EPISODE_COLOURS["coarse activation S_a"]) * 0.6 * v
                   ).astype(np.uint8)
            layers.append("coarse activation S_a")
    if trajectory:
        xy = np.array([s.position[:2] for s in trajectory])
        pts = px(xy).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, EPISODE_COLOURS["agent path"], max(1, scale // 2), cv2.LINE_AA)
        if np.ptp(xy, axis=0).max() > 0:  # a path that has not left the start is hidden under it
            layers.append("agent path")
    r = max(3, int(round(0.15 / grid.cell * scale)))
    cv2.circle(img, tuple(int(v) for v in px(episode.start_position)), r, EPISODE_COLOURS["start"], -1)
    goal_rgb = EPISODE_COLOURS["goal (true), arrow: its view"]
    cv2.circle(img, tuple(int(v) for v in px(episode.goal_position)), r, goal_rgb, -1)
    layers += ["start", "goal (true), arrow: its view"]
    if est_T is not None:
        T = np.asarray(est_T, np.float64)
        if T_world_odom is not None:
            T = np.asarray(T_world_odom) @ T
        c = tuple(int(v) for v in px(T[:2, 3]))
        cv2.drawMarker(img, c, EPISODE_COLOURS["goal estimated by the agent"], cv2.MARKER_TILTED_CROSS, 3 * r,
                       max(1, scale // 2))
        layers.append("goal estimated by the agent")
    return np.ascontiguousarray(img[::-1]), layers


def layers_caption(layers: Sequence[str]) -> str:
    """``"frontier cyan, coarse activation S_a red, ..."``: the drawn layers with their colours in words."""
    words = {"frontier": "frontiers cyan", "coarse activation S_a": "coarse activation S_a red",
             "agent path": "path orange", "start": "start green", "goal (true), arrow: its view": "goal red",
             "goal estimated by the agent": "estimated goal magenta", "agent map: explored": "explored light grey",
             "agent map: occupied": "occupied dark"}
    return ", ".join(words[k] for k in layers if k in words)


def episode_figure(grid, trajectory, episode, agent, est_T=None, row: Optional[Mapping] = None, scale: int = 4,
                   T_world_odom: Union[str, np.ndarray, None] = "auto"):
    """The matplotlib figure of ``episodes/ID.png``: :func:`episode_bev` on axes in metres (world x, y), a legend
    of what is drawn, a 1 m scale bar and a title (episode, agent, outcome, the agent's pose source; for an
    agent in its own odometry frame, that its map and goal were moved into the world by the true start pose)."""
    from matplotlib.patches import Patch
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    plt = _pyplot()
    if isinstance(T_world_odom, str):
        T_world_odom = odometry_to_world(agent, trajectory)
    img, layers = episode_bev(grid, trajectory, episode, agent, est_T, scale, T_world_odom)
    H, W = grid.shape
    x0, y0 = float(grid.origin[0]) - grid.cell / 2, float(grid.origin[1]) - grid.cell / 2
    extent = (x0, x0 + W * grid.cell, y0, y0 + H * grid.cell)
    aspect = (extent[3] - extent[2]) / max(extent[1] - extent[0], 1e-6)
    fig, ax = plt.subplots(figsize=(7.8, float(np.clip(5.2 * aspect, 3.5, 9.0)) + 0.9))
    ax.imshow(img, extent=extent, origin="upper", interpolation="nearest")
    ax.set_xlabel("x (m), world")
    ax.set_ylabel("y (m), world")
    row = dict(row or {})
    pose = row.get("agent_pose") or ("none" if T_world_odom is not None else None)
    outcome = ""
    if row.get("success") is not None:
        outcome = (f": {'success' if row['success'] else 'failure'}, SPL {float(row.get('spl') or 0):.2f}, "
                   f"{row.get('steps', '?')} steps, {float(row.get('distance_to_goal') or 0):.2f} m to the goal")
    title = f"episode {getattr(episode, 'episode_id', '?')} ({getattr(episode, 'scene_id', '')}){outcome}"
    sub = f"agent {getattr(agent, 'name', type(agent).__name__)}" + (f", agent pose {pose}" if pose else "")
    if T_world_odom is not None:
        sub += ": its map and goal drawn in the world by the true start pose"
    ax.set_title(title + "\n" + sub, fontsize=9)
    handles = [Patch(facecolor=np.array(EPISODE_COLOURS[k]) / 255.0, edgecolor="0.2", label=k) for k in layers]
    ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0,
              title="legend", title_fontsize=8)
    ax.add_artist(AnchoredSizeBar(ax.transData, 1.0, "1 m", "lower right", pad=0.4, color="black",
                                  frameon=True, size_vertical=grid.cell / 2, label_top=True))
    fig.tight_layout()
    return fig


def episode_picture(path: PathLike, grid, trajectory, episode, agent, est_T=None, row: Optional[Mapping] = None,
                    scale: int = 4) -> Path:
    """``navigate``'s ``episodes/ID.png``: :func:`episode_figure`, written atomically."""
    return _save_figure(episode_figure(grid, trajectory, episode, agent, est_T, row, scale), path)
