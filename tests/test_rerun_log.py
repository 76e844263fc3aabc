"""rerun visual logs: the .rrd file is written and holds the documented entity paths (skips without rerun-sdk)."""
from __future__ import annotations

import numpy as np
import pytest

from iglnav_geo.errors import ConfigError
from iglnav_geo.geometry.camera import Camera


def test_rerun_log_writes_the_documented_entities(tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk not installed (optional extra .[viz])")
    from iglnav_geo.data.frame import RGBDFrame
    from iglnav_geo.gaussians.types import Gaussians
    from iglnav_geo.rerun_log import RerunLog, entity_paths

    rng = np.random.default_rng(0)
    cam = Camera.from_hfov(32, 24, np.radians(90))
    n = 500
    q = np.tile([1.0, 0, 0, 0], (n, 1))
    g = Gaussians.from_rgb(rng.normal(size=(n, 3)), q, np.full((n, 3), 0.01), np.full(n, 0.9), rng.random((n, 3)))
    path = tmp_path / "run.rrd"
    with RerunLog(path, max_points=100) as log:
        for k in range(3):
            log.set_step(k)
            T = np.eye(4)
            T[0, 3] = 0.25 * k
            log.frame(RGBDFrame(np.zeros((24, 32, 3), np.uint8), np.ones((24, 32), np.float32), cam, T, float(k), k))
            log.gaussians(g)
            log.trajectory(np.array([[0, 0, 0], [0.25 * k + 0.1, 0, 0]]))
            log.activation(rng.random((20, 30)))
            log.scalar("inliers", 10 * k)
        log.goal(cam, np.eye(4), np.zeros((24, 32, 3), np.uint8))
    paths = entity_paths(path)
    for p in ("/world/agent/camera", "/world/agent/camera/rgb", "/world/agent/camera/depth", "/world/map",
              "/world/trajectory", "/world/goal/camera", "/bev/activation", "/metrics/inliers"):
        assert p in paths, (p, sorted(paths))


def test_rerun_path_errors_name_the_path(tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk not installed (optional extra .[viz])")
    from iglnav_geo.rerun_log import RerunLog

    with pytest.raises(ConfigError, match="does not exist"):
        RerunLog(tmp_path / "missing" / "run.rrd")
    with pytest.raises(ConfigError, match="not an .rrd"):
        RerunLog(tmp_path / "run.txt")
