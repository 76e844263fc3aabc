"""``iglnav run-robot SOURCE --agent igl --goal-photo IMG``: a real photo as the goal. On a replay the actions are
only logged; run.json says when the stopper fired and which goal pose was found. The test replays a shared
7-Scenes segment with a real colour frame from OUTSIDE that segment (the 300..499 recording) as the goal photo."""
from __future__ import annotations

import json

import numpy as np
import pytest

from iglnav_geo.cli import main
from tests.conftest import shared_path


def _one_error(capsys, args) -> str:
    rc = main([str(a) for a in args])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_goal_options_need_a_goal_photo_and_a_goal_seeking_agent(tmp_path, capsys):
    import cv2

    img = tmp_path / "g.png"
    cv2.imwrite(str(img), np.zeros((48, 64, 3), np.uint8))
    e = _one_error(capsys, ["run-robot", "sim:builtin:apartment-0", "--goal-hfov", "60", "--out", tmp_path / "r"])
    assert "--goal-photo" in e
    e = _one_error(capsys, ["run-robot", "sim:builtin:apartment-0", "--agent", "random", "--goal-photo", img,
                            "--out", tmp_path / "r"])
    assert "--agent" in e and "igl" in e
    e = _one_error(capsys, ["run-robot", "sim:builtin:apartment-0", "--agent", "igl", "--goal-photo",
                            tmp_path / "missing.png", "--out", tmp_path / "r"])
    assert "missing.png" in e
    assert not (tmp_path / "r").exists()


def test_episode_goal_carries_depth_and_hfov_into_the_agents_goal_image():
    from iglnav_geo.navigate.agents import EpisodeGoal
    from iglnav_geo.navigate.goal import goal_image

    d = np.ones((4, 6), np.float32)
    g = goal_image(EpisodeGoal(rgb=np.zeros((4, 6, 3), np.uint8), camera=None, protocol=None, episode_id="x",
                                depth=d, hfov_hint=1.0))
    assert g.depth is d and g.camera is None and g.hfov_hint == 1.0 and g.name == "x"


@pytest.mark.slow
@pytest.mark.shared_data
def test_replay_finds_a_real_goal_photo_from_outside_the_segment(tmp_path, capsys):
    """Replay frames 240..299 of the tuning segment; the goal is frame 30 of the 300..499 recording (frame 330,
    not in the replay), its raw colour photo with its own camera (fx 525.5). Its pose (colour camera, KinectFusion
    world) is found within 10 cm, reported in the ground-truth world aligned at the first replayed frame."""
    import cv2

    from iglnav_geo.data import open_dataset
    from iglnav_geo.geometry import se3

    seg = shared_path("7scenes-redkitchen")
    other = open_dataset(shared_path("7scenes-redkitchen-300-499"))
    goal, T_true = other.goal_image(30)
    cv2.imwrite(str(tmp_path / "goal.png"), goal.rgb[:, :, ::-1])
    (tmp_path / "cam.json").write_text(json.dumps(goal.camera.to_dict()))
    out = tmp_path / "run"
    rc = main(["run-robot", str(seg), "--frames", "240:300", "--agent", "igl", "--goal-photo",
               str(tmp_path / "goal.png"), "--goal-camera", str(tmp_path / "cam.json"), "--steps", "100",
               "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "goal localized" in text
    g = json.loads((out / "run.json").read_text())["summary"]["goal"]
    assert g["T_world_cam"] is not None and g["found_step"] is not None
    assert "stopper_first_fired_step" in g
    dt, dr = se3.pose_error(np.asarray(g["T_world_cam_ground_truth_world"]), T_true)
    assert dt < 0.10, (dt, np.degrees(dr), g["source"])
    assert np.degrees(dr) < 5.0


def test_an_agent_that_looks_for_a_goal_needs_a_goal_photo(tmp_path, capsys):
    from test_bad_input import _seven

    seven = _seven(tmp_path / "s", n=3)
    for agent in ("igl", "match-only"):
        e = _one_error(capsys, ["run-robot", seven, "--agent", agent, "--out", tmp_path / "r"])
        assert "--goal-photo" in e and agent in e
    assert not (tmp_path / "r").exists()


def test_the_loop_runs_as_many_steps_as_the_replay_has_frames():
    """A 5-frame replay with --steps 100: the progress range is 5 long and runs to its end (5 of 5)."""
    from iglnav_geo.data import RGBDFrame
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.navigate.agents import EpisodeGoal, make_agent
    from iglnav_geo.robot.base import ReplayRobot
    from iglnav_geo.robot.loop import run_robot
    from iglnav_geo.sim import get_protocol

    cam = Camera(8, 6, 5.0, 5.0, 3.5, 2.5)
    frames = [RGBDFrame(np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), cam, T_world_cam=np.eye(4),
                        timestamp=float(i), index=i) for i in range(5)]
    seen = []

    def bar(it):
        seen.append(len(it))
        for x in it:
            yield x
            seen.append(x)

    pr = get_protocol("nrns")
    run = run_robot(ReplayRobot(frames), make_agent("random", pr), EpisodeGoal(frames[0].rgb, cam, pr, "g"),
                    max_steps=100, odometry=None, progress=bar)
    assert seen == [5, 0, 1, 2, 3, 4]  # the whole range: a progress bar ends at 5 of 5
    assert run.steps == 4 and len(run.poses) == 5 and all(p is None for p in run.poses)  # poses hidden
    run = run_robot(ReplayRobot(frames), make_agent("random", pr), EpisodeGoal(frames[0].rgb, cam, pr, "g"),
                    max_steps=2, odometry=None, progress=bar)
    assert run.steps == 2 and len(run.poses) == 2


def test_odometry_none_hands_the_replays_poses_to_the_agent(tmp_path, capsys):
    from test_bad_input import _seven

    from iglnav_geo.data import open_dataset, read_tum_trajectory

    seven = _seven(tmp_path / "s", n=3)
    assert main(["run-robot", str(seven), "--odometry", "none", "--out", str(tmp_path / "r"), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["odometry"] == "none" and s["frames"] == 3 and s["ate_rmse_m"] is None
    _, P = read_tum_trajectory(tmp_path / "r" / "trajectory.txt")
    ds = open_dataset(seven)
    assert np.allclose(P, np.stack([ds[i].T_world_cam for i in range(3)]), atol=1e-6)


def test_the_goal_summary_says_what_the_stopper_and_the_final_fine_pass_did(capsys):
    from iglnav_geo.cli.cmd_robot import _print_run

    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    goal = {"photo": "x/goal.png", "stopper_checks": 4, "stopper_first_fired_step": None, "stopper_fired_steps": [],
            "T_world_cam": T.tolist(), "found_step": 7, "source": "observation",
            "final_fine": {"status": "not_localized", "reason": "too few inliers", "kept": None}}
    pose = {"T_world_cam": T.tolist(), "frame": "the odometry frame (the first camera at the first frame: x right, "
            "y down, z forward)", "gravity_aligned": {"T_world_cam": T.tolist(), "heading_deg": 10.0,
                                                       "pitch_deg": -5.0, "gravity": "estimated"},
            "ground_truth_world": None}
    s = {"source": "d", "steps": 9, "agent": "igl", "frames": 10, "odometry": "slam", "out": "o", "ate_rmse_m": None,
         "tracking": {"ok": 10, "degraded": 0, "lost": 0}, "goal": goal}
    _print_run({"summary": s, "goal_pose": pose, "files": ["o/goal_pose.json", "o/goal.png"]})
    out = capsys.readouterr().out
    assert "the stopper did not fire in 4 checks; goal localized at step 7 (observation)" in out
    assert "final fine pass on the whole map: not_localized (too few inliers); the estimate above is kept" in out
    assert "goal camera at (1.000, 2.000, 3.000) m in the odometry frame (the first camera" in out
    assert "wrote o/goal_pose.json, o/goal.png" in out
    goal.update(stopper_checks=0, T_world_cam=None, final_fine=None)
    _print_run({"summary": s, "goal_pose": {**pose, "T_world_cam": None}, "files": []})
    out = capsys.readouterr().out
    assert "the stopper was never asked; goal not localized" in out and "goal camera at" not in out
