from __future__ import annotations

import math

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError, EpisodeError
from iglnav_geo.sim.motion import Simulator
from iglnav_geo.sim.protocols import ActuationNoise, get_protocol
from tests._simscenes import box_room


@pytest.fixture(scope="module")
def room():
    return box_room(4.0, 4.0)


def test_forward_and_turns_follow_the_protocol(room):
    sim = Simulator(room, get_protocol("nrns"))
    f = sim.reset([1.0, 1.0, 0.0], 0.0)
    assert f.rgb.shape == (240, 320, 3) and f.camera.hfov == pytest.approx(math.radians(120))
    assert f.T_world_cam[2, 3] == pytest.approx(1.25)
    sim.step("move_forward")
    assert np.allclose(sim.state.position[:2], [1.25, 1.0])
    sim.step("turn_left")
    assert sim.state.yaw == pytest.approx(math.radians(15))
    sim.step("move_forward")
    assert np.allclose(sim.state.position[:2], [1.25 + 0.25 * math.cos(math.radians(15)),
                                                1.0 + 0.25 * math.sin(math.radians(15))])
    assert sim.path_length == pytest.approx(0.5)
    sim.step("turn_right", render=False)
    sim.step("turn_right", render=False)
    assert sim.state.yaw == pytest.approx(math.radians(-15))
    h = Simulator(room, get_protocol("habitat"))
    h.reset([1.0, 1.0, 0.0], 0.0, render=False)
    h.step("turn_left", render=False)
    assert h.state.yaw == pytest.approx(math.radians(10))


def test_collision_slides_along_the_wall(room):
    """Heading 45 deg into the wall x = 4 (navigable up to x = 3.9): the x motion stops at the boundary, the y
    motion continues, as Habitat's navmesh sliding does."""
    sim = Simulator(room, get_protocol("nrns"))
    sim.reset([3.8, 1.0, 0.0], math.radians(45), render=False)
    y0 = sim.state.position[1]
    res = [sim.step("move_forward", render=False) for _ in range(3)]
    assert any(r.collided for r in res)
    x, y = sim.state.position[:2]
    assert 3.85 < x < 3.95
    # total y gain: more than the pure 45-deg component would give after stopping at the wall
    assert y - y0 > 3 * 0.25 * math.sin(math.radians(45)) - 0.02
    # straight into the wall: no progress, collided
    sim.reset([3.8, 2.0, 0.0], 0.0, render=False)
    sim.step("move_forward", render=False)
    r = sim.step("move_forward", render=False)
    assert r.collided and sim.state.position[0] < 3.95 and sim.state.position[1] == pytest.approx(2.0, abs=1e-6)


def test_actuation_noise_is_seeded_and_sized(room):
    def run(seed):
        sim = Simulator(room, get_protocol("nrns"), noise=ActuationNoise(), seed=seed)
        sim.reset([1.0, 2.0, 0.0], 0.0, render=False)
        for a in ["move_forward"] * 4 + ["turn_left"] * 3:
            sim.step(a, render=False)
        return sim.state.position.copy(), sim.state.yaw

    (p1, y1), (p2, y2), (p3, _) = run(1), run(1), run(2)
    assert np.allclose(p1, p2) and y1 == y2
    assert not np.allclose(p1, p3)
    assert abs(p1[0] - 2.0) < 0.2 and abs(y1 - math.radians(45)) < math.radians(10)


def test_bad_actions_and_states(room):
    sim = Simulator(room, get_protocol("nrns"))
    with pytest.raises(ConfigError):
        sim.step("move_forward")
    with pytest.raises(EpisodeError, match="navigable"):
        sim.reset([-2.0, 1.0, 0.0], 0.0)
    sim.reset([1.0, 1.0, 0.0], 0.0, render=False)
    with pytest.raises(ConfigError, match="unknown action"):
        sim.step("jump")
    sim.step("stop", render=False)
    assert sim.done
    with pytest.raises(EpisodeError):
        sim.step("move_forward")
