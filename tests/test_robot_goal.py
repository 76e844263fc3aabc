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
    from iglnav_geo.navigate.igl import _goal_image

    d = np.ones((4, 6), np.float32)
    g = _goal_image(EpisodeGoal(rgb=np.zeros((4, 6, 3), np.uint8), camera=None, protocol=None, episode_id="x",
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
