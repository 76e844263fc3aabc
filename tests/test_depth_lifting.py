"""One depth-lifting helper: ``sample_depth``'s absolute and relative edge tests, and the agent's observation
lifting built on the relative one."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError
from iglnav_geo.localize.views import sample_depth


def _step_depth(near: float, far: float) -> np.ndarray:
    d = np.full((10, 12), near, np.float32)
    d[:, 6:] = far
    d[8, 1] = 0.0
    return d


def test_relative_edge_test_scales_with_the_depth():
    uv = np.array([[5.4, 3.0], [2.0, 2.0], [9.0, 4.0], [1.0, 7.0], [0.0, 0.0]])
    far = _step_depth(10.0, 10.2)    # 0.2 m step at 10 m: 2 % of the depth
    np.testing.assert_allclose(sample_depth(far, uv, 0.05), [0.0, 10.0, 10.2, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(sample_depth(far, uv, max_rel_jump=0.03), [10.0, 10.0, 10.2, 0.0, 0.0], rtol=1e-6)
    near = _step_depth(1.0, 1.04)    # 4 cm at 1 m: 4 %, inside the absolute 5 cm, an edge for 3 %
    np.testing.assert_allclose(sample_depth(near, uv, 0.05), [1.0, 1.0, 1.04, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(sample_depth(near, uv, max_rel_jump=0.03), [0.0, 1.0, 1.04, 0.0, 0.0], rtol=1e-6)


@pytest.mark.parametrize("kw", [{}, {"max_jump": 0.05, "max_rel_jump": 0.03}])
def test_sample_depth_needs_exactly_one_edge_test(kw):
    with pytest.raises(ConfigError, match="max_rel_jump"):
        sample_depth(_step_depth(1.0, 2.0), np.zeros((1, 2)), **kw)


def test_observation_pixels_lift_with_the_clipped_pixels_depth_at_their_own_position():
    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.geometry.camera import Camera
    from iglnav_geo.navigate.goal import lift_observation_pixels

    cam = Camera(12, 10, 8.0, 8.0, 5.5, 4.5)
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    depth = _step_depth(2.0, 2.1)    # 5 % step: an edge for the default 3 %
    frame = RGBDFrame(rgb=np.zeros((10, 12, 3), np.uint8), depth=depth, camera=cam, T_world_cam=T)
    uv = np.array([[-0.4, 0.2], [2.0, 3.0], [5.6, 3.0], [11.0, 9.0], [1.0, 7.6]])
    pts, ok = lift_observation_pixels(frame, uv)
    np.testing.assert_array_equal(ok, [True, True, False, True, False])
    z = np.array([2.0, 2.0, 2.1])
    want = np.stack([(uv[ok, 0] - 5.5) / 8.0 * z, (uv[ok, 1] - 4.5) / 8.0 * z, z], 1) + T[:3, 3]
    np.testing.assert_allclose(pts, want, rtol=1e-6)
    assert lift_observation_pixels(frame, uv, max_rel_jump=0.06)[1].tolist() == [True, True, True, True, False]
