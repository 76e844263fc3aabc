"""SLAM (iglnav_geo.odometry.slam / tracking / loops / posegraph): the pose graph undoes injected drift, loops are
found and verified on simulator frames, the Gaussians re-anchor to corrected keyframes, tracking against the map
recovers a known trajectory, and bad input fails in one line."""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from iglnav_geo.geometry.se3 import make_pose, so3_exp
from tests.conftest import shared_path


def _ate(P, G):
    from iglnav_geo.odometry import ate_rmse

    return ate_rmse(np.asarray(P), np.asarray(G))


def _drifted(gt: np.ndarray, yaw_per_step: float, trans_per_step: float, rng) -> np.ndarray:
    """Dead reckoning of ``gt``'s relative motions, each corrupted by a constant yaw bias and a sideways slip."""
    out = [gt[0]]
    for a, b in zip(gt[:-1], gt[1:]):
        rel = np.linalg.inv(a) @ b
        err = make_pose(so3_exp([0.0, yaw_per_step, 0.0]), [trans_per_step, 0.0, 0.0])  # camera y is down
        err[:3, 3] += rng.normal(0.0, 1e-4, 3)
        out.append(out[-1] @ rel @ err)
    return np.stack(out)


def _drifted_circle(n: int, rng):
    """``n`` poses on a 2 m circle (the truth) and the same circle with drift accumulated step by step."""
    gt = np.stack([make_pose(so3_exp([0, 0, 2 * math.pi * i / n]), [2 * math.cos(2 * math.pi * i / n),
                                                                     2 * math.sin(2 * math.pi * i / n), 0.0])
                   for i in range(n)])
    return gt, _drifted(gt, 0.02, 0.005, rng)


def test_pose_graph_closes_a_drifted_circle_and_resists_a_wrong_loop(rng):
    import gtsam  # noqa: F401
    from iglnav_geo.odometry.posegraph import PoseGraph

    n = 30
    gt, est = _drifted_circle(n, rng)
    g = PoseGraph()
    for T in est:
        g.add_node(T)
    for i in range(n - 1):
        g.add_edge(i, i + 1, np.linalg.inv(est[i]) @ est[i + 1], 0.01, 0.01)
    g.add_edge(0, n - 1, np.linalg.inv(gt[0]) @ gt[-1], 0.01, 0.01, "loop", robust=True)
    g.add_edge(5, 20, make_pose(np.eye(3), [0.5, 0, 0]), 0.01, 0.01, "loop", robust=True)  # a wrong closure
    before = _ate(est, gt)
    rep = g.optimize()
    after = _ate(g.poses, gt)
    assert rep["error_after"] < rep["error_before"]
    assert before > 0.2 and after < before / 3, (before, after)


def test_pose_graph_window_holds_the_older_nodes(rng):
    """PoseGraph.window: only the newest nodes move, the older ones stay exactly where they were (those an edge
    reaches enter held), the closure still pulls the window's end towards the truth; a window covering the graph
    gives the full optimisation."""
    import gtsam  # noqa: F401
    from iglnav_geo.odometry.posegraph import PoseGraph

    n = 30
    gt, est = _drifted_circle(n, rng)

    def graph(window):  # the residual check off: this is about which nodes move
        g = PoseGraph(window=window, max_loop_residual_m=1.0, max_loop_residual_rad=1.0)
        for T in est:
            g.add_node(T)
        for i in range(n - 1):
            g.add_edge(i, i + 1, np.linalg.inv(est[i]) @ est[i + 1], 0.01, 0.01)
        g.add_edge(0, n - 1, np.linalg.inv(gt[0]) @ gt[-1], 0.01, 0.01, "loop", robust=True)
        return g

    g = graph(10)
    rep = g.optimize()
    assert rep["nodes"] == 12 and rep["held"] == 2   # nodes 20..29, plus 19 and 0 held (their edges reach in)
    np.testing.assert_array_equal(np.stack(g.poses[:20]), est[:20])
    assert np.linalg.norm(g.poses[-1][:3, 3] - gt[-1][:3, 3]) < 0.5 * np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3])
    full, wide = graph(None), graph(n)
    full.optimize()
    wide.optimize()
    np.testing.assert_allclose(np.stack(wide.poses), np.stack(full.poses), atol=1e-9)


def _sim_loop_frames(n=2, radius=0.25, seed=0):
    """A camera on a circle in a built-in apartment, looking outwards, back to its start: frames and truth."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.sim import get_protocol, load_scene
    from iglnav_geo.sim.motion import camera_pose
    from iglnav_geo.sim.navigable import build_navgrid
    from iglnav_geo.sim.sensor import render_frame

    pr = get_protocol("nrns")
    scene = load_scene("builtin:apartment-0")
    grid = build_navgrid(scene, 0.1, pr.agent_height_m)
    r = np.random.default_rng(seed)
    comp = grid.largest_component()
    cs = np.stack([grid.sample_navigable(r, comp) for _ in range(300)])
    c = cs[np.argmax(grid.signed_distance(cs))]  # the most open spot: the walls are far, the views differ
    cam = Camera(320, 240, 260.0, 260.0, 159.5, 119.5)
    frames, poses = [], []
    for i in range(n):
        a = 2 * math.pi * i / n
        p = np.array([c[0] + radius * math.cos(a), c[1] + radius * math.sin(a), grid.floor_z])
        T = camera_pose(p, a, pr.camera_height_m)
        frames.append(render_frame(scene, cam, T, index=i, timestamp=i / 10.0))
        poses.append(T)
    return frames, np.stack(poses)


@pytest.mark.shared_data
def test_loop_found_and_verified_on_a_real_there_and_back_sequence_with_injected_drift():
    """Real 7-Scenes frames 0..60 played forward then 56..0 back (a loop with real images and true poses); keyframes
    every 5th frame, their poses carrying injected drift (a yaw bias of 0.5 deg and 5 mm of slip per frame: ~60 deg
    and ~0.6 m by the end). Loop candidates (distance + pooled ORB), PnP + ICP verification and the robust pose
    graph must find the closure and cut the ATE at least three-fold."""
    import gtsam  # noqa: F401
    from iglnav_geo.data import open_dataset
    from iglnav_geo.odometry.loops import LoopConfig, candidates, make_keyframe, verify
    from iglnav_geo.odometry.posegraph import PoseGraph

    ds = open_dataset(shared_path("7scenes-redkitchen"))
    order = list(range(0, 61)) + list(range(56, -1, -1))  # back keyframes 52, 47, ..: not the forward images
    kf_idx = order[::5]
    P = ds.poses()
    gt = P[order]
    est = _drifted(gt, math.radians(0.5), 0.005, np.random.default_rng(1))[::5]
    gt_kf = P[kf_idx]
    cfg = LoopConfig(min_gap_keyframes=6, radius_m=3.0, max_angle_rad=2.0)
    g = PoseGraph()
    kfs, found = [], []
    for k, i in enumerate(kf_idx):
        f = ds[i]
        kfs.append(make_keyframe(k, i, f.rgb, f.depth, f.camera, cfg, f.depth[::4, ::4]))
        g.add_node(est[k])
        if k:
            g.add_edge(k - 1, k, np.linalg.inv(est[k - 1]) @ est[k], 0.003, 0.005)
        for c in candidates(kfs[-1], kfs, g.poses, cfg):
            T, info = verify(kfs[-1], kfs[c], f.camera, cfg)
            if T is not None:
                g.add_edge(c, k, T, cfg.sigma_rot, cfg.sigma_trans, "loop", robust=True)
                found.append((c, k, T))
    assert found, "no loop closure found"
    # a verified closure is right: its relative pose matches the truth within 2 cm / 1 deg
    for c, k, T in found:
        err = np.linalg.inv(np.linalg.inv(gt_kf[c]) @ gt_kf[k]) @ T
        ang = math.degrees(math.acos(np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)))
        assert np.linalg.norm(err[:3, 3]) < 0.02 and ang < 1.0, (c, k, err)
    before = _ate(est, gt_kf)
    rep = g.optimize()
    after = _ate(g.poses, gt_kf)
    print(f"{len(found)} loops, {len(rep['rejected_loops'])} rejected; ATE {100 * before:.1f} -> {100 * after:.1f} cm")
    assert after <= before / 3, (before, after)


def test_slam_tracks_a_synthetic_room_and_reports_keyframes():
    """The whole method (geometric refinement) on the textured box room of tests/test_odometry.py (2 mm depth
    noise, known poses), at 320x240: ATE under 1 cm, the map refinement used on most frames, keyframes fewer than
    frames. Measured 0.52 cm with the defaults (a map render shared by up to 6 frames and kept through pose-graph
    optimisations, the keyframe blend, the trajectory smoother); with a render shared by 3 frames and redone at
    each optimisation 0.53 cm, 0.89 cm without the smoother, 0.51 cm without it but with a render per frame
    (TrackConfig.render_every=1): the shared render is what costs there (registration against a render from
    frames back)."""
    import kiss_icp  # noqa: F401
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.odometry import OdometryConfig, run_odometry
    from tests.test_odometry import _render, _room, _room_path

    gt = _room_path(60)
    frames = _render(_room(), gt, cam=Camera(320, 240, 240.0, 240.0, 159.5, 119.5))
    cfg = OdometryConfig()
    cfg.slam.track.method = "point_to_plane"  # the procedural texture is sharper than the map: see TrackConfig
    res = run_odometry(frames, method="slam", config=cfg, align_first_to="gt")
    ate = _ate(res.poses, gt)
    s = res.slam
    print(f"ATE {100 * ate:.2f} cm, counts {s['counts']}, keyframes {len(s['keyframes'])}, "
          f"loops {len(s['loop_closures'])}")
    assert ate < 0.010
    assert s["counts"]["refined"] >= len(frames) // 2
    assert 2 <= len(s["keyframes"]) < len(frames) // 2
    assert res.seconds_per_frame > 0 and s["seconds"]["integration"] > 0


def _three_keyframes(config):
    """A Slam holding three keyframes of the synthetic room (frames 0, 10, 20), the third one's graph pose off by
    3 cm / 1.1 deg (tracking drift), joined by odometry edges only; and the true poses."""
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.odometry.loops import LoopConfig, make_keyframe
    from iglnav_geo.odometry.slam import Slam
    from iglnav_geo.odometry.tracking import MapTracker
    from tests.test_odometry import _render, _room, _room_path

    gt = _room_path(60)[[0, 10, 20]]
    cam = Camera(320, 240, 240.0, 240.0, 159.5, 119.5)
    frames = _render(_room(), gt, cam=cam)
    s = Slam(config)
    s.tracker = MapTracker(cam, s.config.track)
    err = make_pose(so3_exp([0.0, 0.02, 0.0]), [0.03, 0.0, 0.0])
    est = [gt[0], gt[1], gt[2] @ err]
    for k, (f, T) in enumerate(zip(frames, est)):
        s.keyframes.append(make_keyframe(k, k, f.rgb, f.depth, cam, LoopConfig(), s._small_depth(f)))
        s.graph.add_node(T)
        if k:
            s.graph.add_edge(k - 1, k, np.linalg.inv(est[k - 1]) @ T, 0.003, 0.005, "odometry")
    return s, gt


def test_dense_keyframe_edge_recovers_the_true_relative_pose_from_a_drifted_estimate():
    """SlamConfig.dense_*: two keyframes of the synthetic room 20 frames apart, the newer one's graph pose off by
    3 cm / 1.1 deg (tracking drift): the dense edge (point-to-plane ICP of the keyframe clouds, no features) lands
    within 5 mm / 0.3 deg of the true relative pose, and the optimised graph moves the keyframe back by the share
    the sigmas give it (two odometry steps of 5 mm against one dense edge of 1 cm: about a third; measured 3.0 ->
    2.0 cm). A keyframe outside dense_radius_m gets no edge."""
    import open3d  # noqa: F401
    import gtsam  # noqa: F401
    from iglnav_geo.geometry.se3 import rotation_angle
    from iglnav_geo.odometry.slam import SlamConfig

    s, gt = _three_keyframes(SlamConfig(loops=False))
    assert s._dense_edges(s.keyframes[2]) == 1   # keyframe 1 is the tracked neighbour (dense_min_gap 2)
    e = s.graph.edges[-1]
    assert (e.i, e.j, e.kind) == (0, 2, "dense")
    R = np.linalg.inv(np.linalg.inv(gt[0]) @ gt[2]) @ e.T_ij
    assert np.linalg.norm(R[:3, 3]) < 0.005 and rotation_angle(R[:3, :3]) < np.radians(0.3), s.dense_log
    before = np.linalg.norm(s.graph.poses[2][:3, 3] - gt[2][:3, 3])
    s.graph.optimize()
    after = np.linalg.norm(s.graph.poses[2][:3, 3] - gt[2][:3, 3])
    print(f"dense edge {s.dense_log[-1]}; keyframe 2 off by {100 * before:.1f} -> {100 * after:.1f} cm")
    assert after < 0.8 * before
    s.config.dense_radius_m = 0.05            # keyframe 0 is ~0.4 m away: out of reach
    assert s._dense_edges(s.keyframes[2]) == 0


def test_slam_gives_the_same_trajectory_twice():
    """SlamConfig.threads = 1 (the default): KISS-ICP's and Open3D's TBB reductions on one thread. On all cores
    7-Scenes 300..499 gave 2.27, 2.51 and 2.49 cm ATE in three runs; on one thread 2.26 cm with the same trajectory
    hash in four runs. Bit-identity is not guaranteed: one run of this test in a fresh clone differed by 4.7e-6 m
    over these 30 frames (all cores: 4-8e-7 m here, so this short sequence cannot tell the two apart; the source
    is not pinned down). So the test asserts repeatability to 0.1 mm
    (an unseeded RANSAC would break it by millimetres) and that Open3D's process-wide thread limit is restored.
    Run in a fresh process, as a CLI command runs: KISS-ICP's first registration in a process fixes TBB's
    parallelism for the whole process (a static global_control), whatever later configs ask."""
    import kiss_icp  # noqa: F401
    import subprocess
    import sys

    code = """
import numpy as np, open3d as o3d
from iglnav_geo.geometry.camera import Camera
from iglnav_geo.odometry import OdometryConfig, run_odometry
from tests.test_odometry import _render, _room, _room_path
gt = _room_path(30)
frames = _render(_room(), gt, cam=Camera(320, 240, 240.0, 240.0, 159.5, 119.5))
cfg = OdometryConfig()
cfg.slam.track.method = "point_to_plane"
limit = o3d.utility.get_max_threads()
a, b = (run_odometry(frames, method="slam", config=cfg).poses for _ in range(2))
print("diff", float(np.abs(a - b).max()), "limit", o3d.utility.get_max_threads() == limit)
"""
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=600,
                         env={**os.environ, "PYTHONPATH": str(root)})
    assert out.returncode == 0, out.stderr[-2000:]
    line = out.stdout.strip().splitlines()[-1]
    print(line)
    diff, restored = line.split()[1], line.split()[3]
    assert float(diff) < 1e-4 and restored == "True", line


def test_gaussians_reanchor_to_their_corrected_keyframe():
    import open3d  # noqa: F401
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig
    from iglnav_geo.odometry.tracking import KeyframeAnchors

    frames, gt = _sim_loop_frames(n=2)
    m = GaussianMap(GaussianMapConfig(voxel_size=0.02, stride=4, feature_dim=1, align="world"))
    a = KeyframeAnchors(m)
    for k, i in enumerate((0, 1)):  # two views half a turn apart: little overlap
        m.integrate(frames[i])
        a.after_integrate(k)
    live = m.live_slots()
    n1 = int((a.kf[live] == 1).sum())
    assert n1 > 100 and int((a.kf[live] == 0).sum()) > 100
    kf0_before = np.sort(m.means[live[a.kf[live] == 0]], axis=0)
    c1_before = m.means[live[a.kf[live] == 1]].mean(0)
    D = make_pose(so3_exp([0, 0, 0.05]), [0.10, -0.05, 0.0])
    moved = a.reanchor(np.stack([np.eye(4), D]))
    assert moved == n1
    live = m.live_slots()
    np.testing.assert_allclose(np.sort(m.means[live[a.kf[live] == 0]], axis=0), kf0_before, atol=1e-6)
    c1_after = m.means[live[a.kf[live] == 1]].mean(0)
    np.testing.assert_allclose(c1_after, D[:3, :3] @ c1_before + D[:3, 3], atol=3e-3)  # voxel merges: mm
    assert abs(int((a.kf[live] == 1).sum()) - n1) <= 0.02 * n1
    # the hash follows: every live Gaussian is found at its own voxel
    keys = np.floor(m.means[live].astype(np.float64) / m.config.voxel_size).astype(np.int32)
    _, found = m._hash.find(m._o3d.core.Tensor(keys))
    assert found.numpy().all()


def test_map_transform_slots_moves_gaussians_and_keeps_their_age():
    """GaussianMap's re-anchoring API on its own: a rigid move of some slots keeps weight and age, the voxel hash
    follows, and a Gaussian moved onto a held voxel merges with it (the older first sighting kept)."""
    import open3d  # noqa: F401
    from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig

    frames, _ = _sim_loop_frames(n=2)
    m = GaussianMap(GaussianMapConfig(voxel_size=0.02, stride=4, feature_dim=0, align="world"))
    m.integrate(frames[0])
    m.integrate(frames[1])
    assert m.slot_count >= len(m) > 0
    s0, s1 = m.live_slots(first_seen=0), m.live_slots(first_seen=1)
    assert len(s1) > 100 and len(s0) > 100 and len(np.intersect1d(s0, s1)) == 0
    w_before, c_before, n_before = float(m.weight[s1].sum()), m.means[s1].astype(np.float64), len(m)
    # far away (10 m): no voxel there is held, so nothing merges with the unmoved map
    D = make_pose(so3_exp([0.0, 0.0, 0.03]), [10.0, 0.0, 0.0])
    after = m.transform_slots(s1, D)
    u = np.unique(after)
    assert after.shape == s1.shape and np.all(after >= 0) and not np.isin(u, s0).any()
    assert len(u) >= 0.9 * len(s1) and len(m) == n_before - len(s1) + len(u)  # a few co-merge after rotating
    assert np.all(m.first_seen[u] == 1) and np.all(m.last_seen[u] == 1)
    # each moved Gaussian is where D puts it, up to a co-merge inside one voxel (measured: 9 mm at most)
    err = np.linalg.norm(m.means[after].astype(np.float64) - (c_before @ D[:3, :3].T + D[:3, 3]), axis=1)
    assert np.median(err) < 1e-5 and err.max() < np.sqrt(3) * m.config.voxel_size
    assert float(m.weight[u].sum()) == pytest.approx(w_before, rel=1e-4)
    keys = np.floor(m.means[m.live_slots()].astype(np.float64) / m.config.voxel_size).astype(np.int32)
    _, found = m._hash.find(m._o3d.core.Tensor(keys))
    assert found.numpy().all()
    # one Gaussian moved exactly onto an older one: they merge into the older slot, which keeps first_seen 0
    a, b = int(u[0]), int(s0[0])
    w_a, w_b = float(m.weight[a]), float(m.weight[b])
    onto = make_pose(np.eye(3), m.means[b].astype(np.float64) - m.means[a].astype(np.float64))
    assert m.transform_slots(np.array([a]), onto)[0] == b
    assert m.first_seen[b] == 0 and m.last_seen[b] == 1 and not m.active[a]
    assert float(m.weight[b]) == pytest.approx(min(w_a + w_b, m.config.max_weight), rel=1e-5)
    assert m.transform_slots(np.array([a]), np.eye(4))[0] == -1  # no longer live


def test_slam_config_round_trip():
    from iglnav_geo.odometry import OdometryConfig

    cfg = OdometryConfig()
    cfg.slam.track.stride = 3
    cfg.slam.loop.radius_m = 0.7
    back = OdometryConfig.from_dict(cfg.to_dict())
    assert back.slam.track.stride == 3 and back.slam.loop.radius_m == 0.7
    assert back.slam.to_dict() == cfg.slam.to_dict()


def test_bad_input_timestamps_and_depthless_frames():
    from dataclasses import replace

    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.errors import DataError
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.odometry import run_odometry

    cam = Camera(32, 24, 30.0, 30.0, 15.5, 11.5)
    f = RGBDFrame(np.zeros((24, 32, 3), np.uint8), np.full((24, 32), 1.0, np.float32), cam, timestamp=1.0)
    with pytest.raises(DataError, match="backwards"):
        run_odometry([f, replace(f, timestamp=0.5, index=1)], method="slam")
    with pytest.raises(DataError, match="no valid depth"):
        run_odometry([replace(f, depth=np.zeros((24, 32), np.float32))] * 2, method="slam")


def test_cli_depthless_frames_one_line_nothing_written(tmp_path, capsys):
    import cv2

    from iglnav_geo.cli import main

    root = tmp_path / "seq"
    root.mkdir()
    for i in range(3):
        cv2.imwrite(str(root / f"frame-{i:06d}.color.png"), np.full((48, 64, 3), 100, np.uint8))
        cv2.imwrite(str(root / f"frame-{i:06d}.depth.png"), np.full((48, 64), 65535, np.uint16))
        np.savetxt(root / f"frame-{i:06d}.pose.txt", np.eye(4))
    (root / "camera-intrinsics.txt").write_text("50 0 31.5\n0 50 23.5\n0 0 1\n")
    out = tmp_path / "o" / "traj.txt"
    rc = main(["odometry", str(root), "--method", "slam", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1 and "depth" in err, err
    assert not out.exists() and not (tmp_path / "o" / "traj.odometry.json").exists()


def test_optimisation_records_stay_bounded(rng):
    """Slam keeps a fixed-size summary per optimisation, not every checked edge's residual: with dense edges the
    graph gains edges at each keyframe and is optimised at most keyframes, and keeping the residual lists grew
    memory with keyframes^2 (58.7 MB per 1,000 frames over the 5,000-frame memory test)."""
    import gtsam  # noqa: F401
    import kiss_icp  # noqa: F401
    from iglnav_geo.odometry.slam import Slam, SlamConfig

    s = Slam(SlamConfig(optimise_window=20))
    g = s.graph
    g.add_node(np.eye(4))
    for k in range(1, 260):
        step = make_pose(so3_exp(rng.normal(0, 0.01, 3)), [0.05, 0.0, 0.0])
        g.add_node(g.poses[-1] @ step)
        g.add_edge(k - 1, k, step, 0.003, 0.005)
        if k > 3:
            g.add_edge(k - 3, k, np.linalg.inv(g.poses[k - 3]) @ g.poses[k], 0.005, 0.01, "dense", robust=True)
            s._optimise(g.poses[-1])
    assert s.counts["optimisations"] == 256 and len(s.optimisations) == 200
    last = s.optimisations[-1]
    assert last["checked_edges"] <= 20 and last["nodes"] == 23   # the window: the 20 newest + 3 held (3 back)
    assert all(isinstance(v, (int, float)) for k, v in last.items() if k != "rejected_loops")
    assert len(last["rejected_loops"]) <= 5


@pytest.mark.slow
def test_memory_is_bounded_over_5000_simulated_frames():
    """5,000 simulated frames (a random agent with actuation noise in builtin:apartment-0, at 64x48 so that the run
    takes minutes, not hours: the stores are bounded by count, not by image size), with small budgets (20,000
    Gaussians, 100 keyframes with data) so that both fill early: they stay under their budgets, and resident memory
    over the second half grows by less than 15 MB per 1,000 frames (what remains is linear by design and small:
    one graph node and one relative pose per keyframe / frame, ~1 KB of pooled descriptor per data-less keyframe).
    Measured with dense keyframe edges on: peak RSS 1,050 MB, 6.2 MB per 1,000 frames over the second half, 4,803
    keyframes (100 with data), 19,259 Gaussians, 1,771 dense edges, 1,124 optimisations (the latest 0.14-0.27 s
    over the 300-keyframe window). At 64x48 KISS-ICP keeps fewer than
    HealthConfig.min_points on every frame, so every frame counts as lost and relocalization (no ORB features at
    that size) never recovers one: this test bounds memory, not tracking. IGLNAV_SLAM_MEMORY_FRAMES shortens it
    (the slope bound is for the full run: over 300 frames the stores are still filling, 26 MB per 1,000
    frames)."""
    import os

    import kiss_icp  # noqa: F401
    import gtsam  # noqa: F401
    from pipelines.bench_odometry import memory_profile
    from iglnav_geo.odometry import OdometryConfig
    from iglnav_geo.odometry.slam import _default_map_config

    n = int(os.environ.get("IGLNAV_SLAM_MEMORY_FRAMES", 5000))
    cfg = OdometryConfig()
    cfg.slam.map = _default_map_config()
    cfg.slam.map.max_gaussians = 20_000
    cfg.slam.loop.max_keyframes_with_data = 100
    r = memory_profile(n, sample_every=max(n // 20, 1), size=(64, 48), config=cfg)
    print({k: v for k, v in r.items() if k != "samples"})
    assert r["frames"] == n
    assert all(s["keyframes_with_data"] <= 100 for s in r["samples"])
    assert all(s["map_gaussians"] <= 20_000 for s in r["samples"])
    assert r["rss_slope_mb_per_1000_frames_second_half"] < 15.0


@pytest.mark.slow
@pytest.mark.shared_data
def test_relocalization_recovers_a_kidnapped_camera():
    """Real 7-Scenes frames 0..118 (every 2nd), then a jump back to frame 20 (0.63 m, 21 degrees away) and on to 68:
    the frame after the jump is flagged lost, relocalized against the keyframes (pooled ORB + PnP + ICP), and the
    frames after it track from there, because the jump does not enter KISS-ICP's motion model (KissOdometry.commit
    ``jumped``). Measured (tuning segment): 1 lost, 1 relocalized, ATE 1.7 cm, at most 2.2 cm after the jump; with
    the jump taken as the constant-velocity step 29.8 cm and 59.5 cm."""
    import kiss_icp  # noqa: F401
    import gtsam  # noqa: F401
    from iglnav_geo.data import open_dataset
    from iglnav_geo.odometry import Tracker, ate_errors

    ds = open_dataset(shared_path("7scenes-redkitchen"))
    order = list(range(0, 120, 2)) + list(range(20, 70, 2))
    jump = 60
    tr = Tracker("slam")
    status = [tr.track(ds[i])[1] for i in order]
    err = ate_errors(tr.slam.trajectory(), ds.poses()[order])
    c = tr.slam.counts
    print(f"counts {c}; error after the jump max {100 * err[jump:].max():.1f} cm, all RMSE "
          f"{100 * np.sqrt(np.mean(err ** 2)):.1f} cm; jump frame {status[jump].reasons}")
    assert c["lost"] >= 1 and c["relocalized"] >= 1
    assert "relocalized" in status[jump].reasons
    assert all(h.status != "lost" for h in status[jump + 1:])
    assert err[jump:].max() < 0.05 and np.sqrt(np.mean(err ** 2)) < 0.03
