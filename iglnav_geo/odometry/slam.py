"""RGB-D SLAM on the project's own Gaussian map: poses that hold without ground truth.

One core object, :class:`Slam`, with one step method, :meth:`Slam.track`. Per frame:
  1. predict: KISS-ICP on the depth cloud (its local map, adaptive threshold; seeded by the source's motion prior
     when there is one, else constant velocity);
  2. refine against the map (:class:`~iglnav_geo.odometry.tracking.MapTracker`): render colour and depth from the
     Gaussian map at the prediction, point-to-plane ICP plus a photometric term against the render, coarse to fine,
     optionally fused with the constant-velocity prediction as a motion prior (``TrackConfig.motion_sigma_trans``
     > 0: it decides the directions the registration leaves weak, a rotation against the sideways shift that
     mimics it; off by default); the refined pose goes back into KISS-ICP's local map and motion model;
  3. keyframe when the frame's overlap with the last keyframe (its depth reprojected) falls below
     ``keyframe_overlap`` (or ``keyframe_max_frames`` passed): a node of the GTSAM pose graph, joined to the last
     keyframe by the tracked motion and, when the source gives (noisy) poses, by their motion with their noise;
  4. loop closure at each keyframe: candidates by distance and by pooled ORB appearance, verified by PnP RANSAC and
     ICP, added as Huber-robust ``BetweenFactorPose3``; and dense keyframe edges: point-to-plane ICP of the new
     keyframe's cloud onto each older keyframe its estimate places near (``SlamConfig.dense_*``, on by default; no
     features, so it holds where ORB finds too little); batch Levenberg-Marquardt over the newest
     ``optimise_window`` keyframes when either added an edge, then the Gaussians re-anchor to their corrected
     keyframes and KISS-ICP's local map moves with the current keyframe. The dense edges undo the drift of
     frame-to-model tracking against a young map (the early frames disagree with the map later frames build):
     tuned on 7-Scenes 0..299, the map from slam poses went from 1.42x to 1.02x the ground-truth map's held-out
     depth error, KF ATE 4.7 -> 2.6 cm (SfM 2.9 -> 3.5 cm: the two ground truths differ by 3.7 cm there);
  5. lost tracking (KISS-ICP lost and the map refinement rejected): relocalize against the keyframes by
     appearance + PnP + ICP (counted in :meth:`Slam.report`); the relocalized pose does not enter KISS-ICP's
     motion model (else the next frame's constant-velocity step repeats the jump);
  6. integrate the frame into the Gaussian map at the refined pose (every keyframe and every ``integrate_every``
     frames; timed apart from tracking).
Every frame's pose is stored relative to its keyframe and to the next one, so the trajectory follows the optimised
graph, each frame by the blend of the two keyframes' corrections (``SlamConfig.blend_keyframes``); then
:meth:`Slam.trajectory` smooths the per-frame poses over the frames on both sides (``SlamConfig.smooth``,
:mod:`iglnav_geo.odometry.smoother`): each registration weighs in by its own information matrix, the camera's
accelerations are penalised (Huber), so the direction a depth registration leaves weak (a turn against the sideways
shift that mimics it) follows the smooth path. The poses :meth:`Slam.track` returns online are not smoothed.
"""
from __future__ import annotations

import time
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

from iglnav_geo.config import ConfigBase
from iglnav_geo.gaussians.map import GaussianMapConfig
from iglnav_geo.odometry.health import FrameHealth
from iglnav_geo.odometry.loops import LoopConfig
from iglnav_geo.odometry.smoother import SmoothConfig
from iglnav_geo.odometry.tracking import TrackConfig


def _default_map_config() -> GaussianMapConfig:
    # tracking needs geometry and colour, not the embedding's features (one channel: the predictor's reshape
    # fails with none); 2 cm voxels, a bounded budget
    return GaussianMapConfig(voxel_size=0.02, stride=4, feature_dim=1, max_gaussians=400_000, align="world",
                             torch_threads=0)


@dataclass
class SlamConfig(ConfigBase):
    """The SLAM stages of the module docstring. Sigmas are the standard deviations of pose-graph factors before
    their robust kernel; the source prior's grow with the square root of the number of frames it spans."""

    track: TrackConfig = field(default_factory=TrackConfig)  # refinement of each frame against the map render
    loop: LoopConfig = field(default_factory=LoopConfig)     # loop-closure candidates and their verification
    map: GaussianMapConfig = field(default_factory=_default_map_config)  # the map the frames are tracked against
    integrate_every: int = 3              # fuse every this many frames into the map (keyframes always), frames
    keyframe_overlap: float = 0.8         # new keyframe when the frame's depth overlap with the last keyframe
    #                                       falls below this fraction
    keyframe_max_frames: int = 30         # ... or when this many frames passed since the last keyframe
    odom_sigma_rot: float = 0.003         # tracked motion between keyframes, radians per keyframe step
    odom_sigma_trans: float = 0.005       # tracked motion between keyframes, metres per keyframe step
    prior_sigma_rot: float = 0.01         # the source's own (noisy) poses, e.g. wheel odometry: radians per frame
    prior_sigma_trans: float = 0.02       # the source's own poses: metres per frame
    loops: bool = True                    # search and add loop closures at each keyframe
    relocalize: bool = True               # on lost tracking, relocalize against the keyframes
    optimise_window: int = 300            # newest keyframes a pose-graph optimisation moves (older ones their
    #                                       edges reach are held; PoseGraph.window): bounds its time and memory
    blend_keyframes: bool = True          # the trajectory moves a frame between two keyframes by the blend of
    #                                       their corrections (by its fraction of the way), not by the earlier's
    #                                       alone: no step where the next keyframe's segment starts
    colour_time: bool = False             # a frame whose colour and depth were taken apart (TUM: 0-20 ms; their
    #                                       timestamps in frame.meta) has its colour turned to the depth's instant
    #                                       (rotation by the predicted turn), is tracked and mapped as one image,
    #                                       and its pose is turned back to the colour's instant (the frame's camera)
    smooth: SmoothConfig = field(default_factory=SmoothConfig)  # trajectory(): the per-frame poses smoothed
    #                                       over both sides (odometry/smoother.py)
    dense_edges: bool = True              # point-to-plane ICP of each new keyframe's cloud onto older keyframes
    #                                       near its estimate, started from the graph's relative pose; a fit
    #                                       becomes a robust "dense" edge, checked like a loop after optimising
    dense_min_gap: int = 2                # keyframes apart, at least (1: the previous keyframe)
    dense_radius_m: float = 1.0           # older keyframes within this distance of the new one's estimate, metres
    dense_max_angle_rad: float = 0.7      # ... and within this viewing-direction angle, radians
    dense_max_pairs: int = 8              # dense edges tried per new keyframe, nearest first
    dense_min_fitness: float = 0.5        # fraction of the new cloud with an ICP correspondence, at least
    dense_max_rmse: float = 0.025         # inlier RMSE of the fit, at most, metres
    dense_max_shift_m: float = 0.08       # the fit moves the estimate by at most this, metres
    dense_max_shift_rad: float = 0.08     # ... and this, radians
    dense_sigma_rot: float = 0.005        # a dense edge's factor, radians
    dense_sigma_trans: float = 0.01       # a dense edge's factor, metres
    keep_render: bool = True              # a pose-graph optimisation keeps the shared map render (its pose moved
    #                                       by the current keyframe's correction) instead of rendering anew
    retry_from_motion: bool = True        # a map refinement rejected from KISS-ICP's pose (too large a
    #                                       correction, or low fitness: the front end drifted off) is tried
    #                                       again from the constant-velocity prediction
    front_end: dict = field(default_factory=lambda: {"pixel_stride": 6, "max_points_per_voxel": 5,
                                                      "source_sample": 3.0, "convergence": 5e-4})
    #                                       KissConfig fields overridden for slam's KISS-ICP prediction (only the
    #                                       start of the map refinement)
    threads: int = 1                      # CPU threads of KISS-ICP and Open3D while slam runs (0: all cores).
    #                                       Open3D's limit holds for each Slam.track call; KISS-ICP's first
    #                                       registration in a process fixes its threads for the whole process
    #                                       (a static tbb::global_control). With more than one thread their
    #                                       reductions run in a schedule-dependent order: trajectories differ
    #                                       between runs


@contextmanager
def _open3d_threads(n: int):
    """Open3D limited to ``n`` CPU threads inside the block (0: unchanged); the previous limit restored after."""
    if n <= 0:
        yield
        return
    import open3d as o3d

    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(n)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


class Slam:
    """``track(frame, prior=None) -> (T_world_cam, FrameHealth)``; ``trajectory()`` gives every frame's pose after
    the latest optimisation. The world is the first frame's camera. ``kiss``: a :class:`KissOdometry` front end
    (its ``num_threads`` should be ``config.threads``, as :class:`~iglnav_geo.odometry.run.Tracker` builds it)."""

    def __init__(self, config: Optional[SlamConfig] = None, kiss=None):
        from iglnav_geo.gaussians.map import GaussianMap
        from iglnav_geo.odometry.kiss import KissConfig, KissOdometry
        from iglnav_geo.odometry.posegraph import PoseGraph
        from iglnav_geo.odometry.tracking import KeyframeAnchors

        self.config = config or SlamConfig()
        self.kiss = kiss or KissOdometry(KissConfig(num_threads=self.config.threads))
        self.map = GaussianMap(self.config.map if self.config.map is not None else _default_map_config())
        self.anchors = KeyframeAnchors(self.map)
        self.graph = PoseGraph(window=self.config.optimise_window)
        self.keyframes: list = []
        self.tracker = None
        self._g = None                       # the map as torch Gaussians for rendering (rebuilt after integration)
        self._frames: list = []              # [keyframe id, T_kf_frame, T_nextkf_frame or None, s] per frame
        self._info: list = []                # per frame: the registration's body-frame information (or None)
        self._cuts: list = []                # per frame: True where it jumped (relocalized) or came with the
        #                                      source's motion prior (a commanded step): no smoothing link
        self._to_colour: list = []           # per frame: the turn from the depth's instant to the colour's, or None
        self._last_stamp: Optional[float] = None
        self._seg_start = 0                  # index in _frames of the latest keyframe's own frame
        self._since_kf = 0
        self._prior_chain: Optional[np.ndarray] = None   # product of source priors since the last keyframe
        self._prior_frames = 0
        self._ref = None                     # the map render frames are registered against (TrackConfig.render_every)
        self._ref_age = 0
        self._map_changed = False
        self.render_every_disabled = self.config.track.render_every <= 1
        self.n = 0
        self.health_stride = 0  # pixel stride of the health check's depth grid (0: the front end's own)
        self.seconds = {"front_end": 0.0, "render_refine": 0.0, "keyframes_loops": 0.0, "integration": 0.0}
        self.frame_seconds: list = []         # per frame, integration excluded (wall clock)
        self.frame_cpu_seconds: list = []     # the same span in process CPU time (all threads): load-independent
        self.dense_log = deque(maxlen=200)   # the latest accepted dense keyframe edges (SlamConfig.dense_*)
        self.loop_log: list = []              # verified loop closures only (rejected ones are counted: memory)
        self._loop_reasons: dict = {}
        self._refine_reasons: dict = {}       # why map refinements were rejected, counted
        self.optimisations = deque(maxlen=200)  # summaries of the latest pose-graph optimisations
        self.counts = {"refined": 0, "refine_rejected": 0, "lost": 0, "relocalized": 0, "relocalize_tries": 0,
                       "reanchored_gaussians": 0, "loop_tries": 0, "renders": 0, "dense_tries": 0, "dense_edges": 0,
                       "optimisations": 0}

    # ------------------------------------------------------------------ per frame
    def track(self, frame, prior: Optional[np.ndarray] = None) -> tuple[np.ndarray, FrameHealth]:
        with _open3d_threads(self.config.threads):
            return self._track(frame, prior)

    def _track(self, frame, prior: Optional[np.ndarray] = None) -> tuple[np.ndarray, FrameHealth]:
        cfg = self.config
        t0, c0 = time.perf_counter(), time.process_time()
        frame, to_colour = self._colour_to_depth_time(frame)
        prop, T, h, H_body = self._predict_refine(frame, prior)
        t2 = time.perf_counter()
        jumped = False
        if h.status == "lost":
            self.counts["lost"] += 1
            if cfg.relocalize and self.keyframes:
                T_rel = self._relocalize(frame, T)
                if T_rel is not None:
                    T, jumped = T_rel, True
                    h.flag("relocalized", "degraded")
                    h.status = "degraded"
        T = self.kiss.commit(prop, T, jumped=jumped)
        if prior is not None:
            P = np.asarray(prior, np.float64)
            self._prior_chain = P if self._prior_chain is None else self._prior_chain @ P
            self._prior_frames += 1
        self._since_kf += 1
        is_kf = not self.keyframes or self._since_kf >= cfg.keyframe_max_frames or \
            self._overlap(frame, T) < cfg.keyframe_overlap
        if is_kf:
            if self.keyframes:
                self._link_segment(T)
            T = self._new_keyframe(frame, T)
            self._seg_start = len(self._frames)
        kf = len(self.keyframes) - 1
        self._frames.append([kf, np.linalg.inv(self.graph.poses[kf]) @ T, None, 0.0])
        self._info.append(H_body if cfg.smooth.enabled else None)
        self._cuts.append(jumped or prior is not None)  # a commanded step is not constant velocity
        self._to_colour.append(to_colour)
        t3 = time.perf_counter()
        self.seconds["keyframes_loops"] += t3 - t2
        self.frame_seconds.append(t3 - t0)
        self.frame_cpu_seconds.append(time.process_time() - c0)
        if is_kf or self.n % cfg.integrate_every == 0:
            self._integrate(frame, T, kf)
        self.seconds["integration"] += time.perf_counter() - t3
        self.n += 1
        return (T.copy() if to_colour is None else T @ to_colour), h

    def _predict_refine(self, frame, prior: Optional[np.ndarray]) -> tuple:
        """Steps 1-2 of the module docstring: ``(KISS-ICP proposal, pose, health, the registration's body-frame
        information or None)``."""
        from iglnav_geo.odometry.kiss import depth_to_points
        from iglnav_geo.odometry.tracking import MapTracker

        cfg = self.config
        t0 = time.perf_counter()
        if self.tracker is None:
            self.tracker = MapTracker(frame.camera, cfg.track)
        pts, grid = depth_to_points(frame.depth, frame.camera, self.kiss.config.pixel_stride)
        if self.health_stride and self.health_stride != self.kiss.config.pixel_stride:
            grid = depth_to_points(frame.depth, frame.camera, self.health_stride)[1]
        prop = self.kiss.propose(pts, grid, prior)
        t1 = time.perf_counter()
        T, h, H_body, _ = self._refine(frame, prop)
        self.seconds["front_end"] += t1 - t0
        self.seconds["render_refine"] += time.perf_counter() - t1
        return prop, T, h, H_body

    def _refine(self, frame, prop) -> tuple:
        """Step 2: ``(pose, health, body-frame information or None, accepted)`` of the frame refined against the
        map render from ``prop``'s pose (the render shared by up to ``render_every`` frames)."""
        cfg = self.config
        T, h = prop.pose, prop.health
        if self._g is None:
            h.source = "slam"
            return T, h, None, False
        tc = cfg.track
        r = self._ref
        if r is None or (self._map_changed and self._ref_age >= tc.render_every - 1) or \
                self._ref_age >= 4 * tc.render_every or \
                self._view_overlap(r["T"], prop.pose) < tc.render_min_coverage:
            r = self._ref = self.tracker.reference(self._g, prop.pose)
            self._ref_age, self._map_changed = 0, False
            self.counts["renders"] += 1
        else:
            self._ref_age += 1
        T_ref, info = self.tracker.refine(self._g, frame.rgb, frame.depth, prop.pose, ref=r, T_motion=prop.guess)
        if not info["accepted"] and cfg.retry_from_motion and info.get("reason") in ("correction_too_large",
                                                                                       "low_fitness"):
            T_ref, info = self._retry_from_motion(frame, prop, r, info)
        if info["accepted"]:
            H_body = self._information(frame) if cfg.smooth.enabled else None
            self.counts["refined"] += 1
            return T_ref, self.kiss.reassess(prop, T_ref, "slam"), H_body, True
        h.source = "slam"
        if info.get("reason") != "map_not_covering":
            self.counts["refine_rejected"] += 1
            self._refine_reasons[info.get("reason")] = self._refine_reasons.get(info.get("reason"), 0) + 1
            h.flag("map_refine_rejected", "degraded" if h.status != "lost" else "lost")
        return T, h, None, False

    def _retry_from_motion(self, frame, prop, r: dict, info: dict) -> tuple:
        """A rejected refinement (KISS-ICP's pose too far from where the map puts the frame) done again from the
        constant-velocity prediction, against a render at the prediction (the shared render may come from the
        drifted pose; rejections are rare, so is this render): ``(pose, info)`` of the retry when it is accepted,
        else the first try's."""
        self.counts["refine_retries"] = self.counts.get("refine_retries", 0) + 1
        r = self._ref = self.tracker.reference(self._g, prop.guess)
        self._ref_age, self._map_changed = 0, False
        self.counts["renders"] += 1
        T2, info2 = self.tracker.refine(self._g, frame.rgb, frame.depth, prop.guess, ref=r, T_motion=prop.guess)
        if not info2["accepted"]:
            return prop.pose, info
        self.counts["refine_retried_accepted"] = self.counts.get("refine_retried_accepted", 0) + 1
        info2["retried_from"] = info.get("reason")
        return T2, info2

    def _information(self, frame) -> Optional[np.ndarray]:
        """The map registration's information for the smoother: point to point over the frame's depth points at
        every ``4 * TrackConfig.stride``-th pixel within the tracking range (:func:`point_information`)."""
        from iglnav_geo.odometry.smoother import point_information

        st = 4 * max(1, int(self.config.track.stride))
        cam = frame.camera
        d = np.asarray(frame.depth[::st, ::st], np.float64)
        v, u = np.nonzero((d > 0) & (d < self.config.track.depth_max))
        z = d[v, u]
        p = np.stack([(u * st - cam.cx) / cam.fx * z, (v * st - cam.cy) / cam.fy * z, z], 1)
        return point_information(p, self.config.smooth.data_sigma_m)

    def _colour_to_depth_time(self, frame) -> tuple:
        """The frame with its colour turned to the depth's instant, and the 4x4 turn from the depth's camera to
        the colour's (None where the frame has no separate depth timestamp or ``colour_time`` is off). The turn is
        the motion model's rotation per frame, by the fraction ``(t_colour - t_depth) / frame interval``; the
        colour is warped by the rotation's homography (the translation in those milliseconds is sub-millimetre)."""
        import cv2

        from iglnav_geo.geometry.se3 import so3_exp, so3_log

        m = frame.meta or {}
        t = m.get("depth_timestamp")
        last, self._last_stamp = self._last_stamp, t
        if not self.config.colour_time or t is None or m.get("rgb_timestamp") is None or last is None or \
                not t > last:
            return frame, None
        f = (float(m["rgb_timestamp"]) - float(t)) / (float(t) - float(last))
        R = so3_exp(f * so3_log(self.kiss.last_delta[:3, :3]))  # R_depthcam_colourcam
        if abs(f) < 1e-6:
            return frame, None
        K = frame.camera.K
        M = K @ R.T @ np.linalg.inv(K)  # depth pixel -> where the colour camera saw it
        rgb = cv2.warpPerspective(frame.rgb, M, (frame.rgb.shape[1], frame.rgb.shape[0]),
                                  flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        S = np.eye(4)
        S[:3, :3] = R
        return replace(frame, rgb=rgb), S

    def _link_segment(self, T_next: np.ndarray) -> None:
        """The frames since the latest keyframe, expressed also relative to the keyframe about to be made at
        ``T_next`` (same world: no optimisation runs between keyframes), with their fraction of the way there:
        :meth:`trajectory` blends the two keyframes' corrections (``SlamConfig.blend_keyframes``)."""
        a, n = self._seg_start, len(self._frames)
        inv_next = np.linalg.inv(T_next)
        P = self.graph.poses
        for j in range(a + 1, n):
            e = self._frames[j]
            e[2] = inv_next @ (P[e[0]] @ e[1])
            e[3] = (j - a) / (n - a)

    def _integrate(self, frame, T: np.ndarray, kf: int) -> None:
        self.map.integrate(replace(frame, T_world_cam=T))
        self.anchors.after_integrate(kf)
        self._g = self.map.gaussians().to_torch() if len(self.map) else None
        self._map_changed = True

    def _view_overlap(self, T_a: np.ndarray, T_b: np.ndarray) -> float:
        """A cheap overlap proxy of two views: 1 for the same pose, falling with the angle between their optical
        axes (against half the narrower field of view) and the baseline (against 0.5 m)."""
        from iglnav_geo.geometry.se3 import rotation_angle

        if self.render_every_disabled:
            return 0.0
        D = np.linalg.inv(T_a) @ T_b
        cam = self.tracker.camera
        half_fov = float(np.arctan(min(cam.width / (2 * cam.fx), cam.height / (2 * cam.fy))))
        return float(max(0.0, 1.0 - rotation_angle(D[:3, :3]) / half_fov - np.linalg.norm(D[:3, 3]) / 0.5))

    def _small_depth(self, frame) -> np.ndarray:
        return self.tracker.small(frame.rgb, frame.depth)[1]

    def _overlap(self, frame, T: np.ndarray) -> float:
        """Fraction of the frame's (tracking-resolution) depth points that the last keyframe saw at the same depth
        (within 5 % of the range)."""
        kf = self.keyframes[-1]
        cam = self.tracker.camera
        d = self._small_depth(frame)[::2, ::2]
        v, u = np.nonzero(d > 0)
        if len(v) == 0:
            return 0.0
        z = d[v, u].astype(np.float64)
        p = np.stack([(2 * u - cam.cx) / cam.fx * z, (2 * v - cam.cy) / cam.fy * z, z], 1)
        R = np.linalg.inv(self.graph.poses[kf.id]) @ T
        q = p @ R[:3, :3].T + R[:3, 3]
        zq = q[:, 2]
        good = zq > 0.1
        uq = np.round(q[good, 0] / zq[good] * cam.fx + cam.cx).astype(int)
        vq = np.round(q[good, 1] / zq[good] * cam.fy + cam.cy).astype(int)
        inside = (uq >= 0) & (uq < cam.width) & (vq >= 0) & (vq < cam.height)
        dk = np.zeros(len(uq))
        dk[inside] = kf.small_depth[vq[inside], uq[inside]]
        hit = inside & (dk > 0) & (np.abs(dk - zq[good]) < 0.05 * zq[good])
        return float(hit.sum() / len(z))

    def _new_keyframe(self, frame, T: np.ndarray) -> np.ndarray:
        from iglnav_geo.odometry.loops import enforce_budget, make_keyframe

        cfg = self.config
        kid = len(self.keyframes)
        kf = make_keyframe(kid, self.n, frame.rgb, frame.depth, frame.camera, cfg.loop, self._small_depth(frame))
        if self.keyframes:  # only the newest keyframe's depth serves the overlap test
            self.keyframes[-1].small_depth = np.zeros((0, 0), np.float32)
        self.keyframes.append(kf)
        self.graph.add_node(T)
        if kid > 0:
            steps = max(self._since_kf, 1)
            prev = self.graph.poses[kid - 1]
            s = np.sqrt(steps / 10.0)  # sigmas are per ~10-frame keyframe step
            self.graph.add_edge(kid - 1, kid, np.linalg.inv(prev) @ T, cfg.odom_sigma_rot * max(s, 0.5),
                                cfg.odom_sigma_trans * max(s, 0.5), "odometry")
            if self._prior_chain is not None and self._prior_frames == steps:
                r = np.sqrt(self._prior_frames)
                self.graph.add_edge(kid - 1, kid, self._prior_chain, cfg.prior_sigma_rot * r,
                                    cfg.prior_sigma_trans * r, "prior", robust=True)
        self._since_kf = 0
        self._prior_chain, self._prior_frames = None, 0
        found = False
        if cfg.loops and kid > 0:
            found = self._close_loops(kf, frame.camera)
        if cfg.dense_edges and kid > 0:
            found = self._dense_edges(kf) > 0 or found
        if found:
            T = self._optimise(T)
        enforce_budget(self.keyframes, self.graph.poses, cfg.loop)
        return T

    def _dense_edges(self, kf) -> int:
        """Dense ICP edges from keyframe ``kf`` to the older keyframes near it (see ``SlamConfig.dense_*``);
        returns how many were added."""
        from iglnav_geo.geometry.se3 import rotation_angle
        from iglnav_geo.odometry.loops import icp_point_to_plane

        cfg = self.config
        P = self.graph.poses
        Tq = P[kf.id]
        near = []
        for k in self.keyframes[:-1]:
            if not k.has_data or k.id > kf.id - cfg.dense_min_gap:
                continue
            G = np.linalg.inv(P[k.id]) @ Tq
            d, a = float(np.linalg.norm(G[:3, 3])), float(rotation_angle(G[:3, :3]))
            if d <= cfg.dense_radius_m and a <= cfg.dense_max_angle_rad:
                near.append((d / cfg.dense_radius_m + a / cfg.dense_max_angle_rad, k, G))
        added = 0
        for _, k, G in sorted(near, key=lambda x: x[0])[:cfg.dense_max_pairs]:
            self.counts["dense_tries"] = self.counts.get("dense_tries", 0) + 1
            T, fit, rmse = icp_point_to_plane(kf.cloud, k.cloud, k.normals, G, cfg.loop.icp_max_dist)
            D = np.linalg.inv(G) @ T
            shift_m, shift_rad = float(np.linalg.norm(D[:3, 3])), float(rotation_angle(D[:3, :3]))
            ok = fit >= cfg.dense_min_fitness and rmse <= cfg.dense_max_rmse and shift_m <= cfg.dense_max_shift_m \
                and shift_rad <= cfg.dense_max_shift_rad
            if not ok:
                continue
            self.dense_log.append({"i": k.id, "j": kf.id, "fitness": fit, "rmse_m": rmse, "shift_m": shift_m,
                                   "shift_rad": shift_rad})
            self.graph.add_edge(k.id, kf.id, T, cfg.dense_sigma_rot, cfg.dense_sigma_trans, "dense", robust=True)
            added += 1
        self.counts["dense_edges"] = self.counts.get("dense_edges", 0) + added
        return added

    def _close_loops(self, kf, camera) -> bool:
        """Verified loop edges from keyframe ``kf`` into the graph; True when any was added."""
        from iglnav_geo.odometry.loops import candidates, verify

        cfg = self.config.loop
        found = False
        for cid in candidates(kf, self.keyframes, self.graph.poses, cfg):
            self.counts["loop_tries"] += 1
            T_c_q, info = verify(kf, self.keyframes[cid], camera, cfg)
            info.update(query=kf.id, frame=kf.frame, candidate_frame=self.keyframes[cid].frame)
            self._loop_reasons[info.get("reason")] = self._loop_reasons.get(info.get("reason"), 0) + 1
            if info.get("reason") == "verified":
                self.loop_log.append(info)
            if T_c_q is None:
                continue
            self.graph.add_edge(cid, kf.id, T_c_q, cfg.sigma_rot, cfg.sigma_trans, "loop", robust=True)
            found = True
        return found

    def _optimise(self, T_current: np.ndarray) -> np.ndarray:
        """Batch LM over the keyframe graph; the map re-anchors; KISS-ICP's local map and motion model follow the
        current keyframe's correction. Returns the current (keyframe) pose after optimisation."""
        from iglnav_geo.odometry.posegraph import pose_delta

        t0 = time.perf_counter()
        old = [P.copy() for P in self.graph.poses]
        rep = self.graph.optimize()
        deltas = np.stack([pose_delta(a, b) for a, b in zip(old, self.graph.poses)])
        moved = self.anchors.reanchor(deltas)
        self.counts["reanchored_gaussians"] += moved
        self.counts["optimisations"] += 1
        if self.map is not None and len(self.map):
            self._g = self.map.gaussians().to_torch()
        D = deltas[-1]
        if self._ref is not None and self.config.keep_render:
            self._ref["T"] = D @ self._ref["T"]  # it shows the map near the current keyframe, which moved by D
        else:
            self._ref = None
        km = self.kiss.local_map
        pts = np.asarray(km.point_cloud())
        if len(pts):
            km.clear()
            km.add_points(pts @ D[:3, :3].T + D[:3, 3])
        self.kiss.last_pose = D @ self.kiss.last_pose
        self.kiss._occ = np.empty(0, dtype=np.int64)
        # a summary, not the per-edge residuals: one optimisation per keyframe over a graph that gains edges
        # would keep O(keyframes^2) of them (the 5,000-frame memory test grew 58.7 MB per 1,000 frames)
        res = rep["loops"]
        self.optimisations.append({
            "frame": self.n, "nodes": rep["nodes"], "edges": rep["edges"], "error_before": rep["error_before"],
            "error_after": rep["error_after"], "checked_edges": len(res),
            "max_residual_m": max((x["residual_m"] for x in res), default=0.0),
            "max_residual_rad": max((x["residual_rad"] for x in res), default=0.0),
            "rejected_loops": rep["rejected_loops"], "reanchored_gaussians": moved,
            "max_correction_m": float(np.linalg.norm(deltas[:, :3, 3], axis=1).max()),
            "seconds": time.perf_counter() - t0})
        return D @ T_current

    def _relocalize(self, frame, T_guess: np.ndarray) -> Optional[np.ndarray]:
        """Pose of a lost frame from the keyframes most similar in appearance (PnP + ICP), or None."""
        from iglnav_geo.odometry.loops import make_keyframe, verify

        cfg = self.config.loop
        self.counts["relocalize_tries"] += 1
        q = make_keyframe(-1, self.n, frame.rgb, frame.depth, frame.camera, cfg, self._small_depth(frame))
        kfs = [k for k in self.keyframes if k.has_data]
        sims = np.array([float(q.pooled @ k.pooled) for k in kfs])
        for i in np.argsort(-sims)[:cfg.max_candidates]:
            T_c_q, _ = verify(q, kfs[i], frame.camera, cfg)
            if T_c_q is not None:
                self.counts["relocalized"] += 1
                return self.graph.poses[kfs[i].id] @ T_c_q
        return None

    # ------------------------------------------------------------------ results
    def trajectory(self) -> np.ndarray:
        """``(N, 4, 4)`` every tracked frame's ``T_world_cam`` after the latest optimisation."""
        from iglnav_geo.geometry.se3 import interpolate

        if not self._frames:
            return np.zeros((0, 4, 4))
        P = self.graph.poses
        out = np.stack([P[k] @ rel for k, rel, _, _ in self._frames])
        if self.config.blend_keyframes:
            j = [i for i, e in enumerate(self._frames) if e[2] is not None]
            if j:
                nxt = np.stack([P[self._frames[i][0] + 1] @ self._frames[i][2] for i in j])
                out[j] = interpolate(out[j], nxt, np.array([self._frames[i][3] for i in j]))
        if self.config.smooth.enabled:
            from iglnav_geo.odometry.smoother import smooth_poses

            n = len(out)
            info = (self._info + [None] * n)[:n]
            cuts = np.array((self._cuts + [False] * n)[:n], bool)
            out = smooth_poses(out, info, self.config.smooth, cuts=cuts[1:])
        for i, S in enumerate(self._to_colour[:len(out)]):
            if S is not None:
                out[i] = out[i] @ S
        return out

    def report(self) -> dict:
        ft = np.asarray(self.frame_seconds) if self.frame_seconds else np.zeros(1)
        verified = self.loop_log
        return {
            "keyframes": [{"id": k.id, "frame": int(k.frame), "has_data": bool(k.has_data)} for k in self.keyframes],
            "loop_closures": [{k: v for k, v in x.items()} for x in verified],
            "loop_candidates_tried": int(sum(self._loop_reasons.values())),
            "dense_edges": {"tried": self.counts["dense_tries"], "accepted": self.counts["dense_edges"],
                            "latest": list(self.dense_log)[-20:]},
            "loop_candidate_outcomes": {str(k): v for k, v in self._loop_reasons.items()},
            "refine_rejected_reasons": {str(k): v for k, v in self._refine_reasons.items()},
            "optimisations": list(self.optimisations),  # the latest 200 (counts["optimisations"]: all)
            "counts": dict(self.counts),
            "seconds": dict(self.seconds),
            "seconds_per_frame_median": float(np.median(ft)),
            "seconds_per_frame_mean": float(np.mean(ft)),
            "cpu_seconds_per_frame_median": float(np.median(self.frame_cpu_seconds or [0.0])),
            "map_gaussians": len(self.map),
            "keyframe_bytes": int(sum(k.nbytes for k in self.keyframes)),
        }
