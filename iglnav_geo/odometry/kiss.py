"""KISS-ICP on point clouds back-projected from depth images: a pure core object with one step method.

KISS-ICP is made for spinning LiDARs (ranges up to 100 m, voxels of ~1 m, a 2 m initial threshold). An indoor RGB-D
camera sees 0.3-5 m at ~1 cm noise and moves ~1-3 cm per frame at 30 Hz, so the defaults here are scaled down
(see :class:`KissConfig` for each choice and why). Deskewing is off: a depth camera exposes a frame at one instant.

The core is built from kiss_icp's own pieces (voxel hash map, adaptive threshold, point-to-point robust ICP), so
that a frame's pose can come from elsewhere when the depth geometry is weak (the "combined" method feeds RGB-D
odometry's pose in with :meth:`KissOdometry.register_frame` ``override_pose``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.odometry.health import FrameHealth, HealthConfig, geometry_conditioning


@dataclass
class KissConfig(ConfigBase):
    """KISS-ICP settings for indoor RGB-D frames (KISS-ICP's own defaults are for driving LiDAR)."""

    min_range: float = 0.2              # depth points nearer than this are dropped, metres
    max_range: float = 5.0              # ... and further than this (also the local map's radius), metres
    voxel_size: float = 0.05            # voxel of KISS-ICP's local map, metres
    pixel_stride: int = 2               # back-project every pixel_stride-th depth pixel in each direction
    max_points_per_voxel: int = 10      # points the local map keeps per voxel
    map_sample: float = 0.5             # the map keeps points this many voxels apart
    source_sample: float = 2.0          # the frame is registered with points this many voxels apart
    initial_threshold: float = 0.1      # start of the adaptive correspondence threshold, metres
    min_motion_th: float = 0.005        # motion model deviations below this do not adapt the threshold, metres
    fixed_threshold: Optional[float] = None  # a fixed correspondence threshold instead of the adaptive one, metres
    max_iterations: int = 500           # ICP iterations per frame, at most
    convergence: float = 1e-4           # ICP stops when the pose update is smaller than this
    num_threads: int = 0                # CPU threads of the registration (0: all cores)
    dense_fallback: bool = True         # a frame whose source sampling leaves fewer than HealthConfig.min_points
    #                                     (a wall close in front) is registered with its map sampling instead

    def validate(self) -> "KissConfig":
        if not (0 <= self.min_range < self.max_range):
            raise ConfigError(f"ranges {self.min_range}..{self.max_range} m", "min_range",
                              "0 <= min_range < max_range")
        if not self.voxel_size > 0:
            raise ConfigError(f"voxel_size {self.voxel_size}", "voxel_size", "a positive size in metres")
        if self.pixel_stride < 1:
            raise ConfigError(f"pixel_stride {self.pixel_stride}", "pixel_stride", "an integer >= 1")
        return self


def depth_to_points(depth: np.ndarray, camera: Camera, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Valid depth pixels (every ``stride``-th) -> ``(N, 3)`` float64 camera-frame points and the ``(h, w, 3)``
    organised grid (NaN where invalid) that the health check uses."""
    d = np.asarray(depth, dtype=np.float64)[::stride, ::stride]
    h, w = d.shape
    u = np.arange(w, dtype=np.float64) * stride
    v = np.arange(h, dtype=np.float64) * stride
    x = (u[None, :] - camera.cx) / camera.fx * d
    y = (v[:, None] - camera.cy) / camera.fy * d
    grid = np.stack([x, y, d], axis=-1)
    valid = d > 0
    grid[~valid] = np.nan
    return grid[valid], grid


class KissOdometry:
    """Frame-to-local-map KISS-ICP. ``register_frame(depth points) -> T_world_cam`` (world = first camera)."""

    def __init__(self, config: Optional[KissConfig] = None, health: Optional[HealthConfig] = None):
        from kiss_icp.mapping import VoxelHashMap
        from kiss_icp.pybind import kiss_icp_pybind
        from kiss_icp.registration import Registration
        from kiss_icp.threshold import FixedThreshold

        self.config = (config or KissConfig()).validate()
        self.health_config = health or HealthConfig()
        c = self.config
        self._pb = kiss_icp_pybind
        self._pre = kiss_icp_pybind._Preprocessor(c.max_range, c.min_range, False, c.num_threads)
        self._reg = Registration(c.max_iterations, c.convergence, c.num_threads)
        self.local_map = VoxelHashMap(c.voxel_size, c.max_range, c.max_points_per_voxel)
        if c.fixed_threshold is not None:
            self._thr = FixedThreshold(c.fixed_threshold)
        else:
            self._thr = kiss_icp_pybind._AdaptiveThreshold(c.initial_threshold, c.min_motion_th, c.max_range)
        self.last_pose = np.eye(4)
        self.last_delta = np.eye(4)
        self.n_frames = 0
        self._occ = np.empty(0, dtype=np.int64)  # coarse voxel keys of registered points (overlap check)

    # -- helpers -----------------------------------------------------------------------------------------------
    def _threshold(self) -> float:
        if hasattr(self._thr, "get_threshold"):
            return float(self._thr.get_threshold())
        return float(self._thr._compute_threshold())

    def _update_threshold(self, deviation: np.ndarray) -> None:
        if hasattr(self._thr, "update_model_deviation"):
            self._thr.update_model_deviation(deviation)
        else:
            self._thr._update_model_deviation(model_deviation=deviation)

    def _voxelize(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v = self.config.voxel_size
        vec = self._pb._Vector3dVector(pts)
        down = np.asarray(self._pb._voxel_down_sample(vec, self.config.map_sample * v))
        source = np.asarray(self._pb._voxel_down_sample(self._pb._Vector3dVector(down), self.config.source_sample * v))
        return source, down

    def _keys(self, pts_world: np.ndarray) -> np.ndarray:
        q = np.floor(pts_world / (2.0 * self.config.voxel_size)).astype(np.int64) + (1 << 20)
        return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]

    # -- the step ----------------------------------------------------------------------------------------------
    def propose(self, points_cam: np.ndarray, grid: Optional[np.ndarray] = None,
                prior: Optional[np.ndarray] = None) -> "Proposal":
        """Register one frame's ``(N, 3)`` camera-frame points against the local map (the map is not changed).

        ``grid``: the organised ``(h, w, 3)`` points (NaN invalid) for the geometry conditioning check.
        ``prior``: the expected motion ``T_prev_cur`` (e.g. a robot's commanded step) instead of constant velocity.
        """
        hc = self.health_config
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        pts = np.asarray(self._pre._preprocess(self._pb._Vector3dVector(pts), np.zeros(len(pts)), np.eye(4)))
        if len(pts) == 0:
            source = down = np.zeros((0, 3))
        else:
            source, down = self._voxelize(pts)
            if self.config.dense_fallback and len(source) < hc.min_points <= len(down):
                source = down
        guess = self.last_pose @ (self.last_delta if prior is None else np.asarray(prior, dtype=np.float64))
        cond = geometry_conditioning(grid, hc.normal_stride) if grid is not None else None
        if self.n_frames == 0 or len(source) < hc.min_points:
            pose = guess  # nothing to align to (first frame) or too few points: coast on the motion model
        else:
            sigma = self._threshold()
            pose = self._reg.align_points_to_map(points=source, voxel_map=self.local_map, initial_guess=guess,
                                                 max_correspondance_distance=3 * sigma, kernel=sigma)
        health = self._assess(source, pose, guess, cond)
        return Proposal(pose=np.asarray(pose, dtype=np.float64), health=health, source=source, down=down,
                        guess=guess, conditioning=cond)

    def _assess(self, source: np.ndarray, pose: np.ndarray, guess: np.ndarray,
                cond: Optional[float], method: str = "kiss-icp") -> FrameHealth:
        overlap = 1.0
        if self.n_frames > 0 and len(source) and len(self._occ):
            world = source @ pose[:3, :3].T + pose[:3, 3]
            overlap = float(np.isin(self._keys(world), self._occ).mean())
        return FrameHealth.assess(self.health_config, n_points=len(source), overlap=overlap, conditioning=cond,
                                  deviation=np.linalg.inv(guess) @ pose, first=self.n_frames == 0, source=method)

    def reassess(self, prop: "Proposal", pose: np.ndarray, method: str) -> FrameHealth:
        """Health of ``prop``'s frame at another pose (the combined method's RGB-D estimate)."""
        return self._assess(prop.source, pose, prop.guess, prop.conditioning, method)

    def commit(self, prop: "Proposal", pose: Optional[np.ndarray] = None, jumped: bool = False) -> np.ndarray:
        """Accept the frame at ``pose`` (default: ICP's): update the threshold, the local map and the motion model.
        ``jumped``: the pose came from elsewhere (a relocalization), not from motion: it neither widens the adaptive
        threshold nor becomes the constant-velocity step."""
        pose = prop.pose if pose is None else np.asarray(pose, dtype=np.float64)
        if len(prop.down):
            if not jumped:
                self._update_threshold(np.linalg.inv(prop.guess) @ pose)
            self.local_map.update(prop.down, pose)
            world = prop.source @ pose[:3, :3].T + pose[:3, 3]
            self._occ = np.union1d(self._occ, self._keys(world))
            if self.n_frames % 50 == 49:
                self._prune_occupancy(pose[:3, 3])
        self.last_delta = np.eye(4) if jumped else np.linalg.inv(self.last_pose) @ pose
        self.last_pose = pose
        self.n_frames += 1
        return pose.copy()

    def register_frame(self, points_cam: np.ndarray, grid: Optional[np.ndarray] = None
                       ) -> tuple[np.ndarray, FrameHealth]:
        """``propose`` then ``commit``: the frame's ``T_world_cam`` and its health."""
        prop = self.propose(points_cam, grid)
        return self.commit(prop), prop.health

    def _prune_occupancy(self, origin: np.ndarray) -> None:
        """Forget seen-space cells beyond ``max_range`` of the camera (the local map forgets those points too)."""
        k = self._occ
        s = 2.0 * self.config.voxel_size
        q = np.stack([(k >> 42) & 0x1FFFFF, (k >> 21) & 0x1FFFFF, k & 0x1FFFFF], axis=1) - (1 << 20)
        centres = (q + 0.5) * s
        self._occ = k[np.linalg.norm(centres - origin, axis=1) <= self.config.max_range + s]


@dataclass
class Proposal:
    """One frame registered but not yet accepted (see :meth:`KissOdometry.commit`)."""

    pose: np.ndarray          # (4, 4) T_world_cam from ICP
    health: FrameHealth
    source: np.ndarray        # (M, 3) camera-frame points used for registration
    down: np.ndarray          # (K, 3) camera-frame points added to the map
    guess: np.ndarray         # (4, 4) constant-velocity prediction
    conditioning: Optional[float] = None
