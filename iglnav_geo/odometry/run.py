"""The odometry runner: frames in, a trajectory with per-frame health out (after kiss-icp's ``OdometryPipeline``).

Methods:
- ``kiss-icp``: KISS-ICP on the depth point cloud (frame to local map).
- ``open3d``: Open3D multi-scale hybrid RGB-D odometry (frame to frame).
- ``combined``: KISS-ICP, and on frames where its health check finds the depth geometry weak, the overlap low or
  the motion jumpy, Open3D RGB-D odometry from the previous frame (seeded with KISS-ICP's motion); the estimate
  whose health is better is kept and the KISS-ICP map continues from it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional, Sequence, Union

import numpy as np

from iglnav_geo.config import ConfigBase, validate_config
from iglnav_geo.errors import ConfigError, DataError, Hint
from iglnav_geo.odometry.health import FrameHealth, HealthConfig, geometry_conditioning
from iglnav_geo.odometry.kiss import KissConfig
from iglnav_geo.odometry.rgbd import RgbdConfig
from iglnav_geo.odometry.slam import SlamConfig

METHODS = ("kiss-icp", "open3d", "combined", "slam")


@dataclass
class OdometryConfig(ConfigBase):
    """The resolved configuration (the odometry command saves it under ``"config"`` in ``<out>.odometry.json``
    beside the trajectory; :meth:`from_dict` loads that back)."""

    method: str = "kiss-icp"        # "kiss-icp", "open3d", "combined" or "slam"
    kiss: KissConfig = field(default_factory=KissConfig)        # KISS-ICP ("kiss-icp", "combined", slam's front end)
    rgbd: RgbdConfig = field(default_factory=RgbdConfig)        # Open3D RGB-D odometry ("open3d", "combined")
    health: HealthConfig = field(default_factory=HealthConfig)  # the per-frame health checks
    slam: SlamConfig = field(default_factory=SlamConfig)        # "slam"
    nominal_fps: float = 30.0        # frame rate of the speed checks when frames carry no increasing timestamps, Hz

    def validate(self) -> "OdometryConfig":
        if self.method not in METHODS:
            raise ConfigError(f"unknown odometry method '{self.method}'", "OdometryConfig.method", " or ".join(METHODS),
                              hint=Hint("method"))
        return self


@dataclass
class OdometryResult:
    poses: np.ndarray               # (N, 4, 4) T_world_cam
    timestamps: np.ndarray          # (N,) seconds
    health: list                    # N FrameHealth
    seconds_per_frame: float        # wall time of the odometry alone (no image reading), mean over frames
    method: str = "kiss-icp"
    indices: Optional[np.ndarray] = None  # (N,) dataset frame numbers
    config: Optional[OdometryConfig] = None
    slam: Optional[dict] = None     # method "slam": keyframes, loop closures, optimisations, stage times

    @property
    def status(self) -> np.ndarray:
        return np.array([h.status for h in self.health])

    def health_summary(self) -> dict:
        """Counts of ok / degraded / lost frames, reasons, and the degraded/lost stretches as frame ranges."""
        st = self.status
        reasons: dict = {}
        for h in self.health:
            for r in h.reasons:
                reasons[r] = reasons.get(r, 0) + 1
        stretches = []
        i = 0
        while i < len(st):
            if st[i] != "ok":
                j = i
                while j + 1 < len(st) and st[j + 1] != "ok":
                    j += 1
                worst = "lost" if (st[i:j + 1] == "lost").any() else "degraded"
                idx = self.indices if self.indices is not None else np.arange(len(st))
                stretches.append({"first": int(idx[i]), "last": int(idx[j]), "status": worst})
                i = j + 1
            else:
                i += 1
        sources: dict = {}
        for h in self.health:
            sources[h.source] = sources.get(h.source, 0) + 1
        return {"ok": int((st == "ok").sum()), "degraded": int((st == "degraded").sum()),
                "lost": int((st == "lost").sum()), "reasons": reasons, "stretches": stretches,
                "pose_sources": sources, "tracking": "lost" if (st == "lost").any() else
                ("degraded" if (st == "degraded").any() else "ok")}


def _frame_dt(ts: np.ndarray, i: int, fps: float) -> float:
    if i > 0 and ts[i] > ts[i - 1]:
        return float(ts[i] - ts[i - 1])
    return 1.0 / fps


class Tracker:
    """Incremental odometry: ``track(frame, prior=None) -> (T_world_cam, FrameHealth)`` one frame at a time (the
    robot loop), the world being the first frame's camera. ``prior``: expected motion ``T_prev_cur`` (a commanded
    step) replacing the constant-velocity prediction."""

    def __init__(self, method: str = "kiss-icp", config: Optional[OdometryConfig] = None):
        config = config or OdometryConfig()
        config.method = method
        self.config = validate_config(config)
        self.method = method
        self.kiss = None
        self.rgbd = None
        self.slam = None
        if method in ("kiss-icp", "combined", "slam"):
            from iglnav_geo.odometry.kiss import KissOdometry

            kc, hc = config.kiss, config.health
            if method == "slam":  # slam's own (cheaper) KISS-ICP prediction settings, on slam's threads
                from dataclasses import replace as _replace

                kc = _replace(kc, **{**config.slam.front_end, "num_threads": config.slam.threads}).validate()
                # a sparser source sampling leaves fewer points on the same surfaces (~1 / sampling^2): the
                # "degraded" point count scales with it, else every frame reads "few_points" (measured: ~340 source
                # points per 7-Scenes frame at slam's 15 cm sampling against warn_points 600, set for 10 cm); the
                # "lost" count (min_points, which also stops registration) is kept
                f = (config.kiss.source_sample / kc.source_sample) ** 2
                if f < 1.0:
                    hc = _replace(hc, warn_points=max(hc.min_points, int(round(hc.warn_points * f))))
            self.kiss = KissOdometry(kc, hc)
        if method == "slam":
            from iglnav_geo.odometry.slam import Slam

            self.slam = Slam(config.slam, kiss=self.kiss)
            # the health's conditioning check on the KISS-ICP method's pixel grid, not the front end's sparser one
            # (at stride 6 neighbouring samples of a 320x240 frame fail the check's depth-jump test: every agent
            # frame read "weak_geometry", conditioning 0-0.02 against 0.25-0.37 at stride 2; simulator, explore)
            self.slam.health_stride = config.kiss.pixel_stride
        self.T = np.eye(4)
        self.last_rel = np.eye(4)
        self.n = 0
        self._last_t: Optional[float] = None
        self.seconds = 0.0
        self.cpu_seconds: list = []  # process CPU time of each frame (map integration included for slam)

    def track(self, fr, prior: Optional[np.ndarray] = None) -> tuple[np.ndarray, FrameHealth]:
        c0 = time.process_time()
        out = self._track(fr, prior)
        self.cpu_seconds.append(time.process_time() - c0)
        return out

    def _track(self, fr, prior: Optional[np.ndarray] = None) -> tuple[np.ndarray, FrameHealth]:
        from iglnav_geo.odometry.kiss import depth_to_points

        t0 = time.perf_counter()
        cfg, hc, i = self.config, self.config.health, self.n
        if i == 0 and self.method in ("open3d", "combined"):
            from iglnav_geo.odometry.rgbd import RgbdOdometry

            self.rgbd = RgbdOdometry(fr.camera, cfg.rgbd)
        prev_T = self.T.copy()
        if self.slam is not None:
            self.T, h = self.slam.track(fr, prior)
            self._finish(fr, h, prev_T)
            self.seconds = float(np.sum(self.slam.frame_seconds))  # map integration excluded
            return self.T.copy(), h
        pts, grid = depth_to_points(fr.depth, fr.camera, cfg.kiss.pixel_stride)
        if self.method == "open3d":
            cond = geometry_conditioning(grid, hc.normal_stride)
            pred = self.last_rel if prior is None else np.asarray(prior, dtype=np.float64)
            rel, fit, _ = self.rgbd.step(fr.rgb, fr.depth, pred)
            guess = self.T @ pred
            if i == 0:
                h = FrameHealth.assess(hc, len(pts), 1.0, cond, np.eye(4), True, "open3d")
            elif rel is None:
                rel = pred
                h = FrameHealth(status="lost", reasons=["no_correspondence"], overlap=0.0, source="open3d")
            else:
                h = FrameHealth.assess(hc, len(pts), fit, cond, np.linalg.inv(guess) @ (self.T @ rel), False,
                                       "open3d")
                if fit < cfg.rgbd.min_fitness:
                    h.flag("low_overlap", "lost")
            if i > 0:
                self.T = self.T @ rel
                self.last_rel = rel
        else:
            kiss = self.kiss
            prop = kiss.propose(pts, grid, prior)
            h, pose = prop.health, prop.pose
            if self.method == "combined":
                prev_pose = kiss.last_pose
                need = i > 0 and not h.ok and "fast_motion" not in h.reasons
                rel, fit, _ = self.rgbd.step(fr.rgb, fr.depth, np.linalg.inv(prev_pose) @ prop.pose, compute=need)
                if need and rel is not None and fit >= cfg.rgbd.min_fitness:
                    alt = prev_pose @ rel
                    h2 = kiss.reassess(prop, alt, "open3d")
                    if _rank(h2) < _rank(h) or (h.weak_geometry and _rank(h2)[:2] <= _rank(h)[:2]):
                        pose, h = alt, h2
            self.T = kiss.commit(prop, pose)
        self._finish(fr, h, prev_T)
        self.seconds += time.perf_counter() - t0
        return self.T.copy(), h

    def _finish(self, fr, h: FrameHealth, prev_T: np.ndarray) -> None:
        """Motion checks against the frame interval; advances the frame counter."""
        from iglnav_geo.geometry.se3 import rotation_angle

        cfg, hc, i = self.config, self.config.health, self.n
        t = float(fr.timestamp)
        if i > 0:
            step = np.linalg.inv(prev_T) @ self.T
            dt = t - self._last_t if self._last_t is not None and t > self._last_t else 1.0 / cfg.nominal_fps
            h.add_motion(hc, float(np.linalg.norm(step[:3, 3])), float(rotation_angle(step[:3, :3])), dt)
        self._last_t = t
        self.n += 1


def run_odometry(frames: Sequence, method: str = "kiss-icp", config: Optional[Union[OdometryConfig, dict]] = None,
                 progress: Optional[Callable[[Iterable], Iterable]] = None,
                 align_first_to: Optional[Union[np.ndarray, str]] = None) -> OdometryResult:
    """Estimate ``T_world_cam`` for every frame of ``frames`` (any sequence of :class:`RGBDFrame`).

    The first frame's pose is the identity, or ``align_first_to`` (a 4x4 pose, or ``"gt"`` for the first frame's
    own ground-truth pose). ``config``: an :class:`OdometryConfig` (or its dict); its method is replaced by
    ``method``. ``progress``: wraps the frame iterator (a tqdm bar).
    """
    if config is None:
        config = OdometryConfig()
    elif isinstance(config, dict):
        config = OdometryConfig.from_dict(config)
    config.method = method
    validate_config(config)
    n = len(frames)
    if n == 0:
        raise DataError("no frames to track", "odometry input", "at least one RGB-D frame")
    it = iter(frames) if progress is None else progress(iter(frames))
    tracker = Tracker(method, config)
    poses, health, ts, idx = [], [], [], []
    first_gt = None
    last_t = None
    for i, fr in enumerate(it):
        if i == 0:
            first_gt = fr.T_world_cam
            if fr.depth is None or not np.any(fr.depth > 0):
                raise DataError("the first frame has no valid depth", f"frame {fr.index}",
                                "RGB-D frames with depth (odometry registers depth)")
        t = float(fr.timestamp)
        if last_t is not None and t < last_t:
            raise DataError(f"timestamps go backwards ({last_t:.6f} s then {t:.6f} s)", f"frame {fr.index}",
                            "non-decreasing frame timestamps")
        last_t = t
        T, h = tracker.track(fr)
        ts.append(float(fr.timestamp))
        idx.append(int(fr.index))
        poses.append(T)
        health.append(h)
    if len(poses) != n:
        raise DataError(f"the frame sequence gave {len(poses)} frames but has length {n}", "odometry input",
                        "a sequence whose iteration matches its length")
    P = np.stack(poses)
    slam = None
    if tracker.slam is not None:
        P = tracker.slam.trajectory()  # every frame after the last pose-graph optimisation
        slam = tracker.slam.report()
    if align_first_to is not None:
        if isinstance(align_first_to, str):
            if align_first_to != "gt" or first_gt is None:
                raise ConfigError(f"align_first_to={align_first_to!r}", "run_odometry",
                                  "a 4x4 pose, or 'gt' with a first frame that has a pose")
            align_first_to = first_gt
        A = np.asarray(align_first_to, dtype=np.float64)
        P = A @ P
    return OdometryResult(poses=P, timestamps=np.asarray(ts), health=health,
                          seconds_per_frame=tracker.seconds / n, method=method, indices=np.asarray(idx),
                          config=config, slam=slam)


def _rank(h: FrameHealth) -> tuple:
    """Order of preference between two estimates of one frame: status first, then the number of reasons."""
    return ({"ok": 0, "degraded": 1, "lost": 2}[h.status], len(h.reasons), -h.overlap)
