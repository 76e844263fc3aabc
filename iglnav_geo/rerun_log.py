"""Visual logs for the rerun viewer (optional extra: ``pip install -e '.[viz]'``), written to a ``.rrd`` file.

Entity paths (stable; tests and users' blueprints rely on them):
- ``world/agent/camera``    the agent camera: ``Transform3D`` (camera-to-world) + ``Pinhole`` + ``rgb`` / ``depth``
- ``world/map``             the Gaussian map as coloured points sized by their largest scale
- ``world/trajectory``      the agent's path so far (line strip)
- ``world/goal/camera``     the goal camera frustum (estimated or true pose) and its photo
- ``bev/activation``        the coarse search's BEV score map S_a as an image
- ``metrics/<name>``        scalars over time
The timeline is ``step`` (agent steps or frame indices). World z-up, camera axes OpenCV (RDF), as everywhere.

    with RerunLog("run.rrd") as rr_log:
        rr_log.set_step(k); rr_log.frame(frame); rr_log.gaussians(gmap.gaussians())
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import numpy as np

from iglnav_geo.errors import ConfigError


def _rerun():
    try:
        import rerun as rr
    except ImportError:
        raise ConfigError("rerun-sdk is not installed", "--rerun", "the optional extra: pip install -e '.[viz]'") \
            from None
    return rr


def check_rrd_path(path: Union[str, Path], option: str = "rerun") -> Path:
    """A ``.rrd`` output path whose folder exists (checked before any work; no file is created here)."""
    p = Path(path)
    if p.suffix.lower() != ".rrd":
        raise ConfigError(f"rerun log '{p}' is not an .rrd file name", option, "a FILE.rrd path")
    if p.is_dir():
        raise ConfigError("rerun log is an existing folder", f"{option} {p}", "a FILE.rrd path")
    if not p.parent.is_dir():
        raise ConfigError(f"folder of the rerun log does not exist: {p.parent}", f"{option} {p}",
                          "a FILE.rrd in an existing folder")
    return p


class RerunLog:
    """A rerun recording saved to ``path`` as it is logged (nothing kept in memory)."""

    def __init__(self, path: Union[str, Path], application_id: str = "iglnav", max_points: int = 200_000):
        path = check_rrd_path(path)
        self._rr = _rerun()
        self.path = path
        self.max_points = int(max_points)
        self.rec = self._rr.RecordingStream(application_id)
        self.rec.save(str(path))
        self.rec.log("world", self._rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> "RerunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.rec is not None:
            self.rec.flush()
            self.rec = None

    def set_step(self, step: int) -> None:
        self._rr.set_time("step", sequence=int(step), recording=self.rec)

    # ------------------------------------------------------------------ logging
    def camera(self, entity: str, camera, T_world_cam: np.ndarray, rgb: Optional[np.ndarray] = None,
               depth: Optional[np.ndarray] = None, color=(255, 160, 0)) -> None:
        rr = self._rr
        T = np.asarray(T_world_cam, np.float64)
        self.rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self.rec.log(entity, rr.Pinhole(focal_length=[camera.fx, camera.fy], principal_point=[camera.cx, camera.cy],
                                        width=camera.width, height=camera.height, camera_xyz=rr.ViewCoordinates.RDF,
                                        color=color, image_plane_distance=0.3))
        if rgb is not None:
            self.rec.log(f"{entity}/rgb", rr.Image(np.asarray(rgb, np.uint8)))
        if depth is not None:
            self.rec.log(f"{entity}/depth", rr.DepthImage(np.asarray(depth, np.float32), meter=1.0))

    def frame(self, frame, entity: str = "world/agent/camera", with_images: bool = True) -> None:
        """An :class:`RGBDFrame` with a pose (frames without one are logged as images only)."""
        if frame.T_world_cam is None:
            if with_images:
                self.rec.log(f"{entity}/rgb", self._rr.Image(frame.rgb))
            return
        self.camera(entity, frame.camera, frame.T_world_cam, frame.rgb if with_images else None,
                    frame.depth if with_images else None)

    def gaussians(self, g, entity: str = "world/map", seed: int = 0) -> None:
        """Map Gaussians as points: colour from the SH DC term, radius = largest scale (subsampled to
        ``max_points``, seeded)."""
        from iglnav_geo.gaussians.types import sh0_to_rgb

        g = g.numpy()
        n = len(g)
        idx = np.arange(n)
        if n > self.max_points:
            idx = np.sort(np.random.default_rng(seed).choice(n, self.max_points, replace=False))
        rgb = np.clip(np.asarray(sh0_to_rgb(g.sh[idx, 0])), 0, 1)
        radii = np.asarray(g.scales[idx]).max(axis=1)
        self.rec.log(entity, self._rr.Points3D(np.asarray(g.means[idx]), colors=(rgb * 255).astype(np.uint8),
                                               radii=radii.astype(np.float32)))

    def trajectory(self, positions: np.ndarray, entity: str = "world/trajectory", color=(245, 140, 20)) -> None:
        p = np.asarray(positions, np.float64).reshape(-1, 3)
        if len(p) >= 2:
            self.rec.log(entity, self._rr.LineStrips3D([p], colors=[color]))

    def goal(self, camera, T_world_cam: np.ndarray, rgb: Optional[np.ndarray] = None,
             entity: str = "world/goal/camera") -> None:
        self.camera(entity, camera, T_world_cam, rgb, color=(220, 30, 30))

    def activation(self, bev_score: np.ndarray, entity: str = "bev/activation") -> None:
        """S_a (X, Y) as an image, +y up (rows = y from the top)."""
        s = np.asarray(bev_score, np.float32)
        finite = np.isfinite(s)
        lo, hi = (float(s[finite].min()), float(s[finite].max())) if finite.any() else (0.0, 1.0)
        img = np.where(finite, (s - lo) / max(hi - lo, 1e-9), 0.0)
        self.rec.log(entity, self._rr.Image((np.flipud(img.T) * 255).astype(np.uint8)))

    def scalar(self, name: str, value: float) -> None:
        self.rec.log(f"metrics/{name}", self._rr.Scalars(float(value)))


def entity_paths(rrd: Union[str, Path]) -> set[str]:
    """The entity paths stored in an ``.rrd`` file (through the ``rerun rrd print`` tool of the installed SDK)."""
    import re
    import shutil
    import subprocess
    import sys

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    out = subprocess.run([exe, "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise ConfigError(f"rerun could not read the recording: {out.stderr.strip()[-200:]}", str(rrd),
                          "an .rrd file written by rerun-sdk")
    return set(re.findall(r" - (/[^\s]*) - ", out.stdout))
