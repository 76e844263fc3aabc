"""``iglnav bench odometry``: every odometry method on the same frames in one run, against the peers used as they
come: ATE RMSE (SE(3)-aligned), RPE (1 frame), seconds per frame (median and mean of the per-frame odometry time,
image decoding excluded, map integration excluded for ``slam``), and peak memory per method.

Segments (frames read into memory first):
- ``7scenes-300-499``: the shared 7-Scenes redkitchen frames 300..499, the VALIDATION segment (nothing here was
  tuned on it; the methods were tuned on frames 0..299). ``quick``: its first 60 frames. ATE against the
  KinectFusion ground truth, and against the SfM pseudo ground truth as ``ate_rmse_m_sfm`` (the two differ by
  2.80 cm ATE on this segment).
- ``replica-sim``: the Replica office0 scan rendered by the simulator's sensor along the first ``replica_frames``
  poses of ``office0/traj.txt`` (600x340), with Kinect-like sensor noise: axial depth noise
  ``sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2`` m (Nguyen, Izadi & Lovell, 3DIMPVT 2012), depth quantised to 1 mm,
  2 % of the depth pixels dropped, Gaussian colour noise of 3/255; seeded. Skipped with ``quick``.

References, measured in the same run on the same frames:
- ``kiss_icp_as_is``: ``kiss_icp.kiss_icp.KissICP`` 1.x with its default config except a 5 cm voxel and no deskew
  (an RGB-D frame has no per-point times), on the full-resolution point cloud.
- ``open3d_legacy_hybrid``: ``open3d.pipelines.odometry.compute_rgbd_odometry`` with the hybrid Jacobian and default
  options at full resolution, frame to frame.

``map_depth`` (per segment, not with ``quick``): the held-out depth error of a map made from this run's ``slam``
poses against one made from the ground truth (every 4th frame mapped, 20 others rendered at each map's own poses;
:mod:`iglnav_geo.pipelines.slam_map_eval`), and their ratio.

``memory``: ``slam`` on ``memory_frames`` simulated frames (1000; 60 with ``quick``), resident memory sampled along
the way and its slope (see :func:`memory_profile`; the 5,000-frame run is the slow test
``tests/test_slam.py::test_memory_is_bounded_over_5000_simulated_frames``, at 64x48).

Timing: ``slam`` rows also give ``cpu_seconds_per_frame_median`` (process CPU time, integration excluded): on a
shared machine under load the wall clock measures the queue, not the method.

Peak memory: each method runs in a forked child; ``peak_rss_mb`` is the child's high-water resident memory
(``VmHWM``, reset at the start through ``/proc/self/clear_refs``), ``peak_extra_mb`` that minus the resident memory
it started with (the frames already loaded).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Optional

import numpy as np

from iglnav_geo.errors import DataError

OURS = ("kiss-icp", "open3d", "combined", "slam")


def _data_root() -> Path:
    root = Path(os.environ.get("IGLNAV_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    if not root.is_dir():
        raise DataError("shared data not found", str(root), "the shared data (../shared/data)")
    return root


def _stats(poses, gt, times) -> dict:
    from iglnav_geo.odometry import ate_rmse, rpe

    t = np.asarray(times, dtype=np.float64)
    return {"ate_rmse_m": ate_rmse(poses, gt), "rpe_m": rpe(poses, gt, 1), "rpe_rad": rpe(poses, gt, 1, "rot"),
            "seconds_per_frame_mean": float(t.mean()), "seconds_per_frame_median": float(np.median(t))}


def _ours(frames, method) -> dict:
    from iglnav_geo.odometry import Tracker

    tr = Tracker(method)
    poses, times, status = [], [], []
    for f in frames:
        t0 = time.perf_counter()
        T, h = tr.track(f)
        dt = time.perf_counter() - t0
        poses.append(T)
        status.append(h.status)
        times.append(dt)
    out: dict = {"tracking": {s: status.count(s) for s in ("ok", "degraded", "lost")}}
    if tr.slam is not None:
        times = tr.slam.frame_seconds  # map integration excluded
        poses = list(tr.slam.trajectory())
        rep = tr.slam.report()
        out["slam"] = {"keyframes": len(rep["keyframes"]), "loop_closures": len(rep["loop_closures"]),
                       "counts": rep["counts"], "stage_seconds": rep["seconds"],
                       "map_gaussians": rep["map_gaussians"], "keyframe_bytes": rep["keyframe_bytes"],
                       "cpu_seconds_per_frame_median": rep["cpu_seconds_per_frame_median"]}
    return {"poses": np.stack(poses), "times": times, **out}


def _kiss_as_is(frames) -> dict:
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.mapping.voxel_size = 0.05
    cfg.data.deskew = False
    odo = KissICP(cfg)
    poses, times = [], []
    for f in frames:
        pts = f.camera.backproject_depth(f.depth)[f.depth > 0]
        t0 = time.perf_counter()
        odo.register_frame(pts, np.zeros(len(pts)))
        times.append(time.perf_counter() - t0)
        poses.append(odo.last_pose.copy())
    return {"poses": np.stack(poses), "times": times}


def _open3d_legacy(frames) -> dict:
    import open3d as o3d

    c = frames[0].camera
    intr = o3d.camera.PinholeCameraIntrinsic(c.width, c.height, c.fx, c.fy, c.cx, c.cy)
    opt = o3d.pipelines.odometry.OdometryOption()
    jac = o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm()
    T = np.eye(4)
    poses, times, prev = [np.eye(4)], [], None
    for f in frames:
        t0 = time.perf_counter()
        cur = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(f.rgb)), o3d.geometry.Image(np.ascontiguousarray(f.depth)),
            depth_scale=1.0, depth_trunc=4.0, convert_rgb_to_intensity=True)
        if prev is not None:
            ok, trans, _ = o3d.pipelines.odometry.compute_rgbd_odometry(cur, prev, intr, np.eye(4), jac, opt)
            if ok:
                T = T @ trans
            poses.append(T.copy())
        times.append(time.perf_counter() - t0)
        prev = cur
    return {"poses": np.stack(poses), "times": times}


def _rss_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return 0


def _child(fn, frames, conn) -> None:
    try:
        try:
            Path("/proc/self/clear_refs").write_text("5")  # reset VmHWM to the current RSS
        except OSError:
            pass
        rss0 = _rss_kb("VmRSS")
        res = fn(frames)
        res["peak_rss_mb"] = _rss_kb("VmHWM") / 1024.0
        res["peak_extra_mb"] = (_rss_kb("VmHWM") - rss0) / 1024.0
        conn.send(res)
    except Exception as e:  # reported in the results, the other methods still run
        conn.send({"error": f"{type(e).__name__}: {e}"})
    finally:
        conn.close()


def _measure(fn, frames) -> dict:
    """Run ``fn(frames)`` in a forked child (its own peak memory); falls back to in-process without fork."""
    import multiprocessing as mp

    try:
        ctx = mp.get_context("fork")
    except ValueError:
        res = fn(frames)
        res["peak_rss_mb"] = _rss_kb("VmHWM") / 1024.0
        return res
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(fn, frames, b))
    p.start()
    b.close()
    res = a.recv()
    p.join()
    return res


def sensor_noise(frame, rng: np.random.Generator):
    """A copy of ``frame`` with the Kinect-like noise of the module docstring."""
    from dataclasses import replace

    d = frame.depth.astype(np.float64)
    ok = d > 0
    sig = 0.0012 + 0.0019 * (d - 0.4) ** 2
    d = np.where(ok, d + rng.normal(size=d.shape) * sig, 0.0)
    d = np.round(d * 1000.0) / 1000.0
    d[rng.random(d.shape) < 0.02] = 0.0
    d[d < 0] = 0.0
    rgb = np.clip(frame.rgb.astype(np.float64) + rng.normal(0.0, 3.0, frame.rgb.shape), 0, 255).astype(np.uint8)
    return replace(frame, rgb=rgb, depth=d.astype(np.float32))


def replica_frames(n: int, scale: float = 0.5, seed: int = 0, step: int = 1) -> tuple[list, np.ndarray]:
    """The Replica office0 mesh rendered along ``traj.txt`` (every ``step``-th of the first ``n * step`` poses)
    with sensor noise: ``(frames, gt poses (n, 4, 4))``."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.data.poses import read_flat_matrices
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    root = _data_root() / "replica-office0"
    if not root.is_dir():
        raise DataError("Replica office0 not found", str(root), "the shared data's replica-office0")
    cam = open_dataset(root).camera.scaled(scale)
    traj = read_flat_matrices(root / "office0" / "traj.txt")[: n * step: step]
    scene = load_scene(root / "office0_mesh.ply", up_axis="z")
    rng = np.random.default_rng(seed)
    frames = []
    for i, T in enumerate(traj):
        rgb, depth = render_rgbd(scene, cam, T)
        frames.append(sensor_noise(RGBDFrame(rgb, depth, cam, T, timestamp=i * step / 30.0, index=i), rng))
    return frames, np.asarray(traj)


def bench_segment(frames: list, gt: np.ndarray, methods=OURS, references: bool = True,
                  progress=None, map_eval: bool = False, other_gt: Optional[dict] = None) -> dict:
    """Every method on ``frames``; with ``map_eval``, ``out["map_depth"]``: the held-out depth error of the map
    made from this run's slam poses against the map made from ``gt`` (:mod:`iglnav_geo.pipelines.slam_map_eval`).
    ``other_gt``: ``{name: poses}`` more ground truths (7-Scenes' SfM pseudo GT), each row's ``ate_rmse_m_NAME``."""
    from iglnav_geo.odometry import ate_rmse

    out: dict = {}
    slam_poses = None
    runs = [(m, (lambda fr, m=m: _ours(fr, m))) for m in methods]
    if references:
        runs += [("kiss_icp_as_is", _kiss_as_is), ("open3d_legacy_hybrid", _open3d_legacy)]
    for name, fn in runs:
        t0 = time.perf_counter()
        res = _measure(fn, frames)
        if "error" in res:
            out[name] = res
            continue
        P = res.pop("poses")
        if name == "slam":
            slam_poses = P
        row = _stats(P, gt, res.pop("times"))
        row.update({f"ate_rmse_m_{k}": ate_rmse(P, G) for k, G in (other_gt or {}).items()})
        row.update(res)
        row["wall_seconds"] = time.perf_counter() - t0
        out[name] = row
        if progress is not None:
            progress(name, row)
    if map_eval and slam_poses is not None:
        from iglnav_geo.pipelines.slam_map_eval import evaluate

        ev = evaluate(frames, gt, slam_poses=slam_poses)
        out["map_depth"] = {"gt_map_m": ev["gt_map"]["depth_error_mean_m"],
                            "slam_map_m": ev["slam_map"]["depth_error_mean_m"], "ratio": ev["ratio"],
                            "map_every": ev["map_every"], "held_out": ev["held_out"]}
    ok = {k: v for k, v in out.items() if "ate_rmse_m" in v}
    if "slam" in ok:
        out["slam_better_than"] = {k: ok["slam"]["ate_rmse_m"] < v["ate_rmse_m"] for k, v in ok.items()
                                   if k != "slam"}
    if "kiss_icp_as_is" in ok:
        ref = ok["kiss_icp_as_is"]["seconds_per_frame_median"]
        out["time_ratio_vs_kiss_icp_as_is"] = {k: v["seconds_per_frame_median"] / ref for k, v in ok.items()}
    return out


def _sfm_poses(root: Path, n: int) -> Optional[np.ndarray]:
    """The 7-Scenes SfM pseudo ground truth of the first ``n`` frames at ``root`` (None where it has none)."""
    from iglnav_geo.data import open_dataset
    from iglnav_geo.data.sevenscenes import reader_options

    try:
        return open_dataset(root, **reader_options(root, None, ground_truth="sfm")).poses()[:n]
    except DataError:
        return None


def run(quick: bool = False, replica_frames_n: int = 300, memory_frames: int = 1000, progress=None) -> dict:
    from iglnav_geo.data import open_dataset

    load0 = os.getloadavg()
    root = _data_root()
    val = root / "7scenes-redkitchen-300-499"
    if not val.is_dir():
        raise DataError("7-Scenes validation frames not found", str(val), "the shared 7scenes-redkitchen-300-499")
    if not quick and not (root / "replica-office0").is_dir():
        raise DataError("Replica office0 not found", str(root / "replica-office0"), "the shared data's replica-office0")
    n = 60 if quick else len(open_dataset(val))

    def sevenscenes(_):
        ds = open_dataset(val)[:n]
        sfm = _sfm_poses(val, len(ds))
        seg = bench_segment(list(ds), ds.poses(), progress=progress, map_eval=not quick,
                            other_gt=None if sfm is None else {"sfm": sfm})
        return {"data": f"7scenes-redkitchen frames 300..{300 + len(ds) - 1} (validation: not tuned on)",
                "frames": len(ds), **seg}

    def replica(_):
        got = _measure(lambda _: dict(zip(("frames", "gt"), replica_frames(replica_frames_n))), None)
        if "error" in got:
            return got
        fr, gt = got["frames"], got["gt"]
        seg = bench_segment(fr, gt, progress=progress, map_eval=True)
        return {"data": f"Replica office0 rendered along traj.txt 0..{len(fr) - 1}, 600x340, Kinect-like sensor "
                        "noise", "frames": len(fr), **seg}

    # each segment in its own child, and the Replica frames rendered in one of their own: a process in which
    # rendering or the map evaluation has started GNU OpenMP threads may not fork the method children any more
    # ("fork() called from a process already using GNU OpenMP, this is unsafe")
    out: dict = {"cpu_count": os.cpu_count(), "quick": quick, "segments": {}}
    out["segments"]["7scenes-300-499"] = _measure(sevenscenes, None)
    if not quick:
        out["segments"]["replica-sim"] = _measure(replica, None)
    out["memory"] = memory_profile(60 if quick else memory_frames, sample_every=20 if quick else 100)
    out["load_average_1min"] = [load0[0], os.getloadavg()[0]]
    return out


def memory_profile(n_frames: int = 5000, sample_every: int = 250, scene: str = "builtin:apartment-0", seed: int = 0,
                   progress=None, size: Optional[tuple] = None, config=None) -> dict:
    """``slam`` on ``n_frames`` simulated frames (a random agent with actuation noise, its commanded steps as the
    motion prior) in this process: resident memory every ``sample_every`` frames, the peak, and the slope over the
    second half (MB per 1000 frames; constant memory: ~0), with the keyframe store and the map against their
    budgets. ``size``: ``(width, height)`` of the simulated camera (the protocol's 320x240 by default; a small one
    makes a 5,000-frame run affordable: the stores are bounded by count, not by the image size). ``config``: an
    :class:`~iglnav_geo.odometry.OdometryConfig` (budgets)."""
    import math
    from dataclasses import replace

    from iglnav_geo.navigate.agents import EpisodeGoal, Observation, make_agent
    from iglnav_geo.odometry import Tracker
    from iglnav_geo.robot.base import SimRobot
    from iglnav_geo.robot.loop import action_motion
    from iglnav_geo.sim import ActuationNoise, Simulator, get_protocol, load_scene

    pr = get_protocol("nrns")
    pr = replace(pr, max_steps=n_frames + 1)
    if size is not None:
        pr = replace(pr, agent_width=int(size[0]), agent_height_px=int(size[1]))
    sim = Simulator(load_scene(scene), pr, noise=ActuationNoise(), seed=seed)
    rng = np.random.default_rng(seed)
    start = sim.grid.sample_navigable(rng, component=sim.grid.largest_component(), min_clearance=0.3)
    sim.reset(np.array([start[0], start[1], 0.0]), float(rng.uniform(-math.pi, math.pi)))
    robot = SimRobot(sim)
    agent = make_agent("random", pr, seed=seed)
    agent.reset(EpisodeGoal(rgb=np.zeros((pr.agent_height_px, pr.agent_width, 3), np.uint8),
                            camera=pr.agent_camera(), protocol=pr, episode_id="memory"))
    tr = Tracker("slam", config)
    samples, prior, t0 = [], None, time.perf_counter()
    for k in range(n_frames):
        f = robot.observe()
        tr.track(f, prior)
        if k % sample_every == 0 or k == n_frames - 1:
            samples.append({"frame": k, "rss_mb": _rss_kb("VmRSS") / 1024.0, "keyframes": len(tr.slam.keyframes),
                            "keyframes_with_data": sum(bool(x.has_data) for x in tr.slam.keyframes),
                            "keyframe_bytes": int(sum(x.nbytes for x in tr.slam.keyframes)),
                            "graph_nodes": len(tr.slam.graph.poses), "map_gaussians": len(tr.slam.map),
                            "seconds": time.perf_counter() - t0})
            if progress is not None:
                progress("memory", samples[-1])
        if robot.done:
            break
        a = agent.act(Observation(frame=f, step=k))
        if a == "stop":
            a = "turn_left"
        robot.act(a)
        prior = action_motion(a, pr.forward_step_m, pr.turn_angle)
    half = [s for s in samples if s["frame"] >= samples[-1]["frame"] / 2]
    slope = None
    if len(half) >= 2:
        x = np.array([s["frame"] for s in half], np.float64)
        y = np.array([s["rss_mb"] for s in half])
        slope = float(np.polyfit(x, y, 1)[0] * 1000.0)
    rep = tr.slam.report()
    return {"frames": samples[-1]["frame"] + 1, "scene": scene, "size": [pr.agent_width, pr.agent_height_px],
            "samples": samples,
            "peak_rss_mb": _rss_kb("VmHWM") / 1024.0, "rss_slope_mb_per_1000_frames_second_half": slope,
            "keyframes": len(rep["keyframes"]), "keyframe_bytes": rep["keyframe_bytes"],
            "keyframes_with_data": sum(k["has_data"] for k in rep["keyframes"]),
            "keyframe_budget": tr.slam.config.loop.max_keyframes_with_data,
            "map_gaussians": rep["map_gaussians"], "map_budget": tr.slam.map.config.max_gaussians,
            "loop_closures": len(rep["loop_closures"]), "counts": rep["counts"],
            "optimisation_seconds_latest": [round(o["seconds"], 3) for o in rep["optimisations"][-5:]],
            "seconds": time.perf_counter() - t0,
            "slam_seconds_per_frame_median": rep["seconds_per_frame_median"]}
