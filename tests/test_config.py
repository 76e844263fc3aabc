"""One config story: every config refuses unknown keys by name (one shared helper, iglnav_geo.config), and what a
run saves as JSON loads back equal and gives the same result."""
from __future__ import annotations

import json

import numpy as np
import pytest

from iglnav_geo.config import ConfigBase, config_from_dict, validate_config
from iglnav_geo.errors import ConfigError
from iglnav_geo.gaussians.embedding import PillarGridConfig
from iglnav_geo.gaussians.map import GaussianMapConfig
from iglnav_geo.localize.coarse import CoarseConfig
from iglnav_geo.navigate.igl import IglConfig
from iglnav_geo.navigate.navigator import NavigatorConfig
from iglnav_geo.odometry.health import HealthConfig
from iglnav_geo.odometry.kiss import KissConfig
from iglnav_geo.odometry.rgbd import RgbdConfig
from iglnav_geo.odometry.run import OdometryConfig
from iglnav_geo.odometry.slam import SlamConfig
from iglnav_geo.odometry.tracking import TrackConfig
from iglnav_geo.render.refine import RefineConfig
from iglnav_geo.sim.protocols import PROTOCOLS, ActuationNoise, Protocol
from pipelines.map_sequence import MapSequenceConfig
from pipelines.train_coarse import TrainCoarseConfig
from pipelines.train_gaussians import TrainConfig


def _predictor_config():
    import torch  # noqa: F401
    from iglnav_geo.networks.gaussian_predictor import PredictorConfig

    return PredictorConfig


def _through_json(d: dict) -> dict:
    return json.loads(json.dumps(d))


CONFIGS = [GaussianMapConfig(voxel_size=0.03, embedding=PillarGridConfig(cell_size=0.2)), OdometryConfig(),
           RefineConfig(stages=(("adam", 0.5, 3, 0.3), ("gn", 1.0, 2, 0.02))), *PROTOCOLS.values(),
           CoarseConfig(camera_z_band=(0.5, 1.8), hfov_hypotheses_deg=(60.0,)), SlamConfig(integrate_every=2),
           TrackConfig(iterations=(3, 2)), KissConfig(voxel_size=0.04), RgbdConfig(iterations=(5, 2)),
           HealthConfig(min_points=100), ActuationNoise(multiplier=2.0), MapSequenceConfig(frames="0:10"),
           TrainCoarseConfig(scenes=(7,)), TrainConfig(scenes=(3, 4), extra={"a": 1}), IglConfig(),
           NavigatorConfig(frontier_min_cells=4)]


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
    import open3d  # noqa: F401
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


@pytest.mark.parametrize("config", [c for c in CONFIGS if not isinstance(c, RefineConfig)],
                         ids=lambda c: type(c).__name__ + "-" + getattr(c, "name", ""))
def test_every_config_uses_the_one_helper(config):
    assert isinstance(config, ConfigBase)
    for name in ("to_dict", "from_dict", "validate"):
        defined = [k for k in type(config).__mro__ if name in vars(k)]
        assert defined[-1] is ConfigBase                  # the helper's, or validate() overridden with checks
        assert name == "validate" or defined == [ConfigBase]


@pytest.mark.parametrize("cls, d, where", [
    (OdometryConfig, {"kiss": {"voxel_size": -0.05}}, "OdometryConfig.kiss.voxel_size"),
    (OdometryConfig, {"rgbd": {"scale": 2.0}}, "OdometryConfig.rgbd.scale"),
    (OdometryConfig, {"method": "orb"}, "OdometryConfig.method"),
    (CoarseConfig, {"voxel": 0.0}, "voxel"),
    (SlamConfig, {"map": {"voxel_size": -1.0}}, "SlamConfig.map.voxel_size"),
])
def test_from_dict_validates_nested_configs_and_names_the_field(cls, d, where):
    with pytest.raises(ConfigError) as e:
        cls.from_dict(d)
    assert e.value.where == where
    built = config_from_dict(cls, d)                      # building alone does not check values ...
    with pytest.raises(ConfigError):
        validate_config(built)                            # ... validate_config does, nested ones included
