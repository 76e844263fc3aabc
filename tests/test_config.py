"""One config story: every config refuses unknown keys by name (one shared helper, iglnav_geo.config), and what a
run saves as JSON loads back equal and gives the same result."""
from __future__ import annotations

import json

import numpy as np
import pytest

from iglnav_geo.config import config_from_dict
from iglnav_geo.errors import ConfigError
from iglnav_geo.gaussians.embedding import PillarGridConfig
from iglnav_geo.gaussians.map import GaussianMapConfig
from iglnav_geo.odometry.run import OdometryConfig
from iglnav_geo.render.refine import RefineConfig
from iglnav_geo.sim.protocols import PROTOCOLS, Protocol


def _predictor_config():
    pytest.importorskip("torch")
    from iglnav_geo.networks.gaussian_predictor import PredictorConfig

    return PredictorConfig


def _through_json(d: dict) -> dict:
    return json.loads(json.dumps(d))


CONFIGS = [GaussianMapConfig(voxel_size=0.03, embedding=PillarGridConfig(cell_size=0.2)), OdometryConfig(),
           RefineConfig(stages=(("adam", 0.5, 3, 0.3), ("gn", 1.0, 2, 0.02))), *PROTOCOLS.values()]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: type(c).__name__ + "-" + getattr(c, "name", ""))
def test_every_config_round_trips_through_json(config):
    back = type(config).from_dict(_through_json(config.to_dict()))
    assert back == config                      # tuples (stages, ranges, resolutions, bins) come back as tuples
    assert back.to_dict() == config.to_dict()


def test_predictor_config_round_trips():
    PredictorConfig = _predictor_config()
    c = PredictorConfig(channels=(8, 16), feature_dim=4)
    back = PredictorConfig.from_dict(_through_json(c.to_dict()))
    assert back == c and isinstance(back.channels, tuple)


@pytest.mark.parametrize("cls, d, bad", [
    (GaussianMapConfig, {"voxel_size": 0.02, "voxel_sise": 0.05}, "voxel_sise"),
    (GaussianMapConfig, {"embedding": {"cell_size": 0.1, "zbin": 0.1}}, "zbin"),      # nested, named in full
    (OdometryConfig, {"method": "kiss-icp", "kiss": {"voxel": 1}}, "voxel"),
    (RefineConfig, {"stage": []}, "stage"),
    (Protocol, {"name": "x", "succes_distance_m": 2.0}, "succes_distance_m"),
])
def test_unknown_keys_are_refused_by_name(cls, d, bad):
    with pytest.raises(ConfigError, match=rf"unknown field {bad}\b") as e:
        cls.from_dict(d)
    assert e.value.where.startswith(cls.__name__)


def test_predictor_config_refuses_unknown_keys():
    PredictorConfig = _predictor_config()
    with pytest.raises(ConfigError, match="unknown fields featuredim, strid"):
        PredictorConfig.from_dict({"strid": 2, "featuredim": 3})


def test_nested_unknown_key_names_its_path():
    with pytest.raises(ConfigError) as e:
        config_from_dict(GaussianMapConfig, {"embedding": {"zbin": 0.1}})
    assert e.value.where == "GaussianMapConfig.embedding"


def test_a_saved_map_config_loads_back_and_maps_the_same(tmp_path, rng):
    pytest.importorskip("open3d")
    from test_map_core import cfg, frames

    from iglnav_geo.gaussians.map import GaussianMap

    config = cfg(voxel_size=0.05)
    (tmp_path / "config.json").write_text(json.dumps(config.to_dict()))
    loaded = GaussianMapConfig.from_dict(json.loads((tmp_path / "config.json").read_text()))
    assert loaded == config
    maps = [GaussianMap(c) for c in (config, loaded)]
    for f in frames(rng, 3):
        for m in maps:
            m.integrate(f)
    a, b = (m.gaussians() for m in maps)
    assert len(a) > 100
    for name in ("means", "quats", "scales", "opacities", "sh", "features"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
