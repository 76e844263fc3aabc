from __future__ import annotations

import gzip
import json
import math

import numpy as np
import pytest

from iglnav_geo.errors import EpisodeError
from iglnav_geo.sim.episodes import generate_episodes, goal_photo_ok, load_episodes, save_episodes
from iglnav_geo.sim.protocols import difficulty_of, get_protocol, path_type_of
from iglnav_geo.sim.scenes import load_scene


@pytest.fixture(scope="module")
def eps():
    return generate_episodes(load_scene("builtin:apartment-7"), get_protocol("freeview-wide"), 6, seed=3)


def test_generated_episodes_follow_the_protocol(eps):
    from iglnav_geo.sim.navigable import build_navgrid

    pr = get_protocol("freeview-wide")
    assert eps.meta["counts"] == {"easy": 2, "medium": 2, "hard": 2}
    grid = build_navgrid(load_scene("builtin:apartment-7"), pr.agent_radius_m, pr.agent_height_m)
    for e in eps.episodes:
        c = e.goal_camera
        assert 75 <= math.degrees(c.camera.hfov) <= 100 and (c.camera.width, c.camera.height) != (320, 240)
        assert 0.5 <= c.height_above_floor <= 2.0 and abs(c.pitch) <= math.radians(40) + 1e-9
        R = c.T_world_cam[:3, :3]
        assert abs(R[2, 0]) < 1e-9  # roll 0: the camera x axis is horizontal
        assert c.T_world_cam[2, 3] == pytest.approx(grid.floor_z + c.height_above_floor)
        assert difficulty_of(e.geodesic_distance) == e.difficulty
        assert e.path_type == path_type_of(e.geodesic_distance, e.euclidean_distance, e.goal_yaw - e.start_yaw) or \
            e.path_type == path_type_of(e.geodesic_distance, e.euclidean_distance,
                                        (e.goal_yaw - e.start_yaw + math.pi) % (2 * math.pi) - math.pi)
        assert grid.is_navigable(e.start_position[:2]) and grid.is_navigable(e.goal_position[:2])
        # the stored geodesic is the simulator's
        assert grid.geodesic(e.goal_position[:2]).at(e.start_position[:2]) == pytest.approx(e.geodesic_distance)
    again = generate_episodes(load_scene("builtin:apartment-7"), pr, 6, seed=3)
    assert [e.to_dict() for e in again.episodes] == [e.to_dict() for e in eps.episodes]


def test_round_trip_gzip_and_plain(eps, tmp_path):
    for name in ("e.json.gz", "e.json"):
        save_episodes(tmp_path / name, eps)
        back = load_episodes(tmp_path / name)
        for a, b in zip(back.episodes, eps.episodes):
            assert (a.episode_id, a.difficulty, a.path_type, a.fov_split) == (b.episode_id, b.difficulty,
                                                                              b.path_type, b.fov_split)
            assert np.allclose(a.start_position, b.start_position) and np.allclose(a.goal_position, b.goal_position)
            assert a.start_yaw == pytest.approx(b.start_yaw, abs=1e-9) and a.goal_camera.camera == b.goal_camera.camera
            assert np.allclose(a.goal_camera.T_world_cam, b.goal_camera.T_world_cam, atol=1e-9)
            assert a.geodesic_distance == b.geodesic_distance
        assert back.protocol == get_protocol("freeview-wide")
    with gzip.open(tmp_path / "e.json.gz") as f:
        doc = json.load(f)
    ep = doc["episodes"][0]
    for k in ("episode_id", "scene_id", "start_position", "start_rotation", "goals", "info", "goal_camera",
              "difficulty", "path_type", "geodesic_distance"):
        assert k in ep


@pytest.mark.parametrize("edit, where", [
    (lambda d: d["episodes"][1].pop("goals"), "episodes[1].goals"),
    (lambda d: d["episodes"][0]["goal_camera"].__setitem__("hfov", "wide"), "episodes[0].goal_camera.hfov"),
    (lambda d: d["episodes"][2].__setitem__("difficulty", "extreme"), "episodes[2].difficulty"),
    (lambda d: d["episodes"][0].__setitem__("start_position", [1, 2]), "episodes[0].start_position"),
    (lambda d: d["episodes"][0]["goal_camera"].__setitem__("T_world_cam", [[2, 0, 0, 0], [0, 1, 0, 0],
                                                                           [0, 0, 1, 0], [0, 0, 0, 1]]),
     "episodes[0].goal_camera.T_world_cam"),
    (lambda d: d.__setitem__("episodes", []), "episodes"),
    (lambda d: d["episodes"][1].__setitem__("difficulty", ["easy"]), "episodes[1].difficulty"),
    (lambda d: d["episodes"][0]["info"].__setitem__("euclidean_distance", None), "episodes[0].info.euclidean_distance"),
    (lambda d: d["episodes"][2]["goal_camera"].__setitem__("height_above_floor", "x"),
     "episodes[2].goal_camera.height_above_floor"),
    (lambda d: d["episodes"][0]["goal_camera"].__setitem__("pitch", [1, 2]), "episodes[0].goal_camera.pitch"),
    (lambda d: d["iglnav"]["protocol"].__setitem__("max_steps", -3), "bad.json: iglnav.protocol"),
    (lambda d: d["iglnav"]["protocol"].__setitem__("bogus", 1), "bad.json: iglnav.protocol"),
])
def test_bad_schema_names_the_field(eps, tmp_path, edit, where):
    d = json.loads(json.dumps(eps.to_dict()))
    edit(d)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(EpisodeError) as e:
        load_episodes(p)
    assert where in str(e.value)


def test_not_json_is_an_episode_error(tmp_path):
    p = tmp_path / "x.json.gz"
    p.write_bytes(b"\x1f\x8b\x08garbage")
    with pytest.raises(EpisodeError, match="not valid"):
        load_episodes(p)


def test_goal_photo_rejection_rules():
    d = np.full((30, 40), 2.0, np.float32)
    assert goal_photo_ok(d)[0]
    wall = d.copy()
    wall[:] = 0.4
    assert goal_photo_ok(wall) == (False, "wall")
    holes = d.copy()
    holes[:12] = 0.0
    assert goal_photo_ok(holes) == (False, "valid_depth")
