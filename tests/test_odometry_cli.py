"""``iglnav odometry`` / ``iglnav run-robot`` / ``iglnav odometry-drift`` end to end: JSON keys, the TUM output's ATE
in evo, one-line errors with exit code 2."""
from __future__ import annotations

import json

import numpy as np
import pytest

from iglnav_geo.cli import main
from tests.conftest import shared_path


def _run(capsys, *args):
    rc = main(list(args))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.mark.shared_data
def test_odometry_cli_json_and_the_same_ate_in_evo(tmp_path, capsys):
    evo_sync = pytest.importorskip("evo.core.sync")
    from evo.core import metrics
    from evo.tools import file_interface

    from iglnav_geo.data import open_dataset, write_tum_trajectory

    data = shared_path("7scenes-redkitchen")
    out = tmp_path / "traj.txt"
    rc, stdout, err = _run(capsys, "odometry", str(data), "--frames", "0:40", "--method", "kiss-icp", "--out", str(out),
                           "--json")
    assert rc == 0, err
    d = json.loads(stdout)
    for k in ("frames", "ate_rmse_m", "rpe_m", "seconds_per_frame", "tracking", "method"):
        assert k in d
    assert d["frames"] == 40 and d["method"] == "kiss-icp"
    assert 0 < d["ate_rmse_m"] < 0.02 and d["rpe_m"] < 0.01 and d["seconds_per_frame"] > 0
    side = json.loads((tmp_path / "traj.odometry.json").read_text())
    assert side["config"]["kiss"]["voxel_size"] == 0.05 and len(side["frames"]) == 40
    import cv2

    plot = cv2.imread(str(tmp_path / "traj.png"))  # top view against the ground truth + error over time
    assert d["plot"] == str(tmp_path / "traj.png") and plot is not None and plot.shape[1] > 800

    ds = open_dataset(data)[0:40]
    write_tum_trajectory(tmp_path / "gt.txt", ds.timestamps(), ds.poses())
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.txt"))
    est = file_interface.read_tum_trajectory_file(str(out))
    assert est.num_poses == 40
    ref, est = evo_sync.associate_trajectories(ref, est)
    est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    assert ape.get_statistic(metrics.StatisticsType.rmse) == pytest.approx(d["ate_rmse_m"], rel=1e-4, abs=1e-6)


@pytest.mark.parametrize("args, needle", [
    (["odometry", "/nonexistent/data", "--out", "x.txt"], "not found"),
    (["odometry", ".", "--method", "orb", "--out", "x.txt"], "--method"),
    (["odometry", ".", "--voxel-size", "-1", "--out", "x.txt"], "--voxel-size"),
    (["run-robot", ".", "--odometry", "magic", "--out", "o"], "--odometry"),
    (["odometry-drift", "--methods", "nope"], "--methods"),
    (["odometry-drift", "--methods", "kiss-icp:nope"], "--methods"),
    (["odometry-drift", "--agent", "oracle"], "--agent"),
    (["odometry-drift", "--protocol", "nope"], "--protocol"),
])
def test_cli_errors_are_one_line(capsys, args, needle):
    rc, out, err = _run(capsys, *args)
    assert rc == 2
    assert err.startswith("error: ") and err.count("\n") == 1 and needle in err
    assert "Traceback" not in err


@pytest.mark.shared_data
def test_run_robot_cli_on_a_bag(tmp_path, capsys):
    import rosbags  # noqa: F401
    from iglnav_geo.data import open_dataset
    from iglnav_geo.robot.bag import write_rgbd_bag

    frames = list(open_dataset(shared_path("7scenes-redkitchen"))[0:8])
    write_rgbd_bag(tmp_path / "bag", frames, color_topic="/c", depth_topic="/d", info_topic="/i")
    rc, out, err = _run(capsys, "run-robot", str(tmp_path / "bag"), "--color-topic", "/c", "--depth-topic", "/d",
                        "--info-topic", "/i", "--out", str(tmp_path / "run"), "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["frames"] == 8 and d["steps"] == 7 and d["tracking"]["lost"] == 0
    assert d["odometry"] == "slam"  # the default when the source gives no poses
    from iglnav_geo.data import read_tum_trajectory

    t, P = read_tum_trajectory(tmp_path / "run" / "trajectory.txt")
    assert P.shape == (8, 4, 4) and np.allclose(P[0], np.eye(4), atol=1e-8)
    assert len(json.loads((tmp_path / "run" / "run.json").read_text())["actions"]) == 7
    rc, out, err = _run(capsys, "run-robot", str(tmp_path / "bag"), "--out", str(tmp_path / "r2"))
    assert rc == 2 and "topic" in err and "--color-topic" in err
    rc, out, err = _run(capsys, "run-robot", str(tmp_path / "bag"), "--color-topic", "/c", "--depth-topic", "/depth",
                        "--info-topic", "/i", "--out", str(tmp_path / "r3"))  # a bag without that depth topic
    assert rc == 2 and err.count("\n") == 1 and "--depth-topic" in err and not (tmp_path / "r3").exists()


def test_help_has_examples(capsys):
    for cmd in ("odometry", "run-robot", "odometry-drift"):
        assert main([cmd, "--help"]) == 0
        assert "Example: iglnav " + cmd in capsys.readouterr().out.replace("\n", " ")


def test_odometry_output_says_what_the_trajectory_is(capsys):
    """slam writes the batch-smoothed trajectory (not the online poses) and says so; unsmoothed slam says it is the
    pose graph's; the other methods write what they tracked."""
    from iglnav_geo.cli.cmd_odometry import _print_odometry
    from iglnav_geo.odometry import OdometryConfig
    from pipelines.odometry_job import trajectory_kind

    cfg = OdometryConfig()
    assert trajectory_kind("slam", cfg) == "batch-smoothed" and trajectory_kind("kiss-icp", cfg) == "online"
    cfg.slam.smooth.enabled = False
    assert trajectory_kind("slam", cfg) == "pose-graph"
    tracking = {"tracking": "ok", "ok": 3, "degraded": 0, "lost": 0, "reasons": {}, "stretches": []}
    for kind, needle in (("batch-smoothed", "is batch-smoothed"), ("pose-graph", "not smoothed"), ("online", None)):
        _print_odometry({"details": "d.json", "out": "t.txt", "method": "slam", "tracking": tracking, "frames": 3,
                         "seconds_per_frame": 0.1, "path_length_m": 1.0, "ate_rmse_m": None, "trajectory": kind}, {})
        out = capsys.readouterr().out
        assert ("written trajectory" in out) == (needle is not None) and (needle is None or needle in out), out
