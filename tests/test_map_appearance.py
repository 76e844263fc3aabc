"""Map appearance: the photometric polish of colours / opacities (gaussians/appearance.py) on synthetic frames
with known geometry, and GaussianMap.set_appearance."""
from __future__ import annotations

import numpy as np
import pytest

import open3d  # noqa: F401
import torch  # noqa: F401

from iglnav_geo.gaussians.appearance import polish_colours, render_photo  # noqa: E402
from iglnav_geo.gaussians.map import GaussianMap  # noqa: E402
from iglnav_geo.geometry.sh import SH_C0  # noqa: E402

from test_map_core import cfg, floor_frame, look_pose  # noqa: E402


def _l1(gmap, f):
    rgb, _, alpha = render_photo(gmap.gaussians(), f.camera, f.T_world_cam)
    m = (f.depth > 0) & (alpha > 0.05)
    return float(np.abs(rgb[m].astype(float) - f.rgb[m].astype(float)).mean()) / 255.0


def test_polish_fits_the_photos_and_leaves_geometry_alone(rng):
    train = [floor_frame(look_pose([0.15 * i, 0.05 * i, 1.2], 0.1 * i, 0.6), i, rng) for i in range(4)]
    held = floor_frame(look_pose([0.22, 0.07, 1.2], 0.15, 0.6), 9, rng)  # between training frames 1 and 2
    m = GaussianMap(cfg(voxel_size=0.05, stride=4))
    for f in train:
        m.integrate(f)
    g0 = m.gaussians()
    before = [_l1(m, f) for f in train]
    held_before = _l1(m, held)
    info = polish_colours(m, train, epochs=4, lr=0.05)
    g1 = m.gaussians()
    after = [_l1(m, f) for f in train]
    # geometry untouched, colours valid, the same Gaussians
    assert len(g1) == len(g0) == info["gaussians"]
    np.testing.assert_array_equal(g1.means, g0.means)
    np.testing.assert_array_equal(g1.scales, g0.scales)
    c = g1.sh[:, 0] * SH_C0 + 0.5
    assert c.min() >= -1e-6 and c.max() <= 1 + 1e-6
    assert info["steps"] == 16 and info["loss_last"] < info["loss_first"]
    # 5 cm voxels smear the 25 cm checker's edges: fitting through the renderer must cut the error by a fifth
    assert np.mean(after) < 0.8 * np.mean(before), (before, after)
    # and it generalises to a view between the training frames (not fitted to them only)
    assert _l1(m, held) < 0.9 * held_before, (held_before, _l1(m, held))


def test_set_appearance_round_trips_and_keeps_integrating(rng):
    f = floor_frame(look_pose([0.0, 0.0, 1.2], 0.0, 0.6), 0, rng)
    m = GaussianMap(cfg())
    m.integrate(f)
    s = m.live_slots()
    rgb = np.tile([[0.25, 0.5, 0.75]], (len(s), 1))
    m.set_appearance(s, rgb, np.full(len(s), 0.5))
    g = m.gaussians()
    np.testing.assert_allclose(g.sh[:, 0] * SH_C0 + 0.5, rgb, atol=1e-6)
    np.testing.assert_allclose(g.opacities, 0.5, atol=1e-6)
    m.integrate(f)  # later frames average into the set values (weights unchanged by set_appearance)
    c = m.gaussians().sh[:, 0] * SH_C0 + 0.5
    assert np.all(np.abs(c - rgb).max(1) > 0.01)


@pytest.mark.shared_data
def test_cli_map_polish(tmp_path, capsys):
    """`iglnav map --polish N`: the polish runs on the kept frames and the summary says so; a bad value is one
    error line."""
    import json

    from iglnav_geo.cli import main
    from tests.conftest import shared_path

    data = shared_path("7scenes-redkitchen")
    out = tmp_path / "m"
    assert main(["map", str(data), "--frames", "0:10:5", "--out", str(out), "--polish", "1"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["polish"]["frames"] == 2 and s["polish"]["steps"] == 2 and s["polish"]["gaussians"] == s["gaussians"]
    assert main(["map", str(data), "--frames", "0:10:5", "--out", str(tmp_path / "x"), "--polish", "-1"]) == 2
    err = capsys.readouterr().err
    assert err.count("error:") == 1 and "--polish" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
