"""The observation-vs-goal matcher (SIFT at one angular resolution): pixel coordinates come back in each image's
own pixels, and it finds narrow-FOV goal cameras from the agent's wide, low-resolution views that ORB at the
photos' own resolutions does not."""
from __future__ import annotations

import math

import numpy as np
import pytest


def _photo(size=(240, 320)):
    from iglnav_geo.sim.textures import photo_crop

    img = photo_crop(np.random.default_rng(3), size, frac=(0.6, 0.9))
    if img is None:
        pytest.skip("no photographs in the installed packages")
    return img


def test_coordinates_come_back_in_each_images_own_pixels():
    """Image b is image a at 3x the focal length (a 3x upscale): every inlier's b pixel is 3x its a pixel (pixel
    centres at integers), within a pixel at b's resolution."""
    import cv2

    from iglnav_geo.localize.matching import ResolutionMatcher, SiftMatcher

    a = _photo()
    b = cv2.resize(a, (a.shape[1] * 3, a.shape[0] * 3), interpolation=cv2.INTER_CUBIC)
    m = ResolutionMatcher(SiftMatcher(), scale=1.5).match(a, 100.0, b, 300.0)
    assert m.n_inliers >= 50, m.info
    err = np.linalg.norm(m.uv_b[m.inliers] - (3 * (m.uv_a[m.inliers] + 0.5) - 0.5), axis=1)
    assert np.median(err) < 1.0 and np.percentile(err, 90) < 2.5, np.percentile(err, [50, 90])
    assert m.info["scale_a"] == 1.5 and m.info["scale_b"] == pytest.approx(0.5)


def test_bad_scale_is_refused():
    from iglnav_geo.errors import ConfigError
    from iglnav_geo.localize.matching import ResolutionMatcher, SiftMatcher

    with pytest.raises(ConfigError):
        ResolutionMatcher(SiftMatcher(), scale=0.0)


def test_narrow_goal_cameras_are_found_from_the_agents_wide_views():
    """Tuning apartment 7, free-view narrow, seed 7 (goal fx 277-430 px, the agent's 92): the agent 0.5-1 m behind
    six goal cameras, facing the same way. ORB on the photos as they are verified 15-20 matches and no PnP
    (measured: none of 6); the observation matcher localized all six within 5 cm (1 cm for five)."""
    from iglnav_geo.localize.matching import OrbMatcher
    from iglnav_geo.localize.types import GoalImage
    from iglnav_geo.navigate.igl import observation_matcher, pnp_from_observation
    from iglnav_geo.sim.episodes import generate_episodes
    from iglnav_geo.sim.motion import Simulator, camera_pose
    from iglnav_geo.sim.protocols import get_protocol
    from iglnav_geo.sim.scenes import load_scene
    from iglnav_geo.sim.sensor import render_rgbd

    class NativeOrb:  # ORB on both photos at their own resolutions (the matcher before session 9)
        def match(self, a, fx_a, b, fx_b):
            return OrbMatcher().match(a, b)

    scene = load_scene("builtin:apartment-7")
    pr = get_protocol("freeview-narrow")
    eps = {e.episode_id: e for e in generate_episodes(scene, pr, 8, 7, scene_id="builtin:apartment-7").episodes}
    sim = Simulator(scene, pr)
    views = [("0", 0.5), ("1", 0.5), ("1", 1.0), ("2", 1.0), ("5", 0.5), ("6", 0.5)]
    found = {"native": 0, "observation": 0}
    for eid, back in views:
        gc = eps[eid].goal_camera
        Tg = np.asarray(gc.T_world_cam)
        rgb, _ = render_rgbd(scene, gc.camera, Tg, pr.max_depth_m)
        goal = GoalImage(rgb=rgb, depth=None, camera=gc.camera, name=eid)
        fwd = Tg[:2, 2] / np.linalg.norm(Tg[:2, 2])
        xy = Tg[:2, 3] - back * fwd
        assert sim.grid.is_navigable(xy)
        frame = sim.sensor.frame(camera_pose(np.array([xy[0], xy[1], sim.grid.floor_z]),
                                             math.atan2(fwd[1], fwd[0]), pr.camera_height_m))
        for name, matcher in (("native", NativeOrb()), ("observation", observation_matcher())):
            T, entry = pnp_from_observation(matcher, frame, goal, 20)
            if T is not None and np.linalg.norm(T[:3, 3] - Tg[:3, 3]) < 0.1:
                found[name] += 1
    assert found["observation"] >= 5, found
    assert found["native"] <= 1, found
