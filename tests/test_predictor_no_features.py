"""GaussianPredictor with no feature channels (feature_dim=0)."""
from __future__ import annotations

import numpy as np
import pytest

import torch

from iglnav_geo.networks.gaussian_predictor import GaussianPredictor, PredictorConfig  # noqa: E402
from tests.test_predictor import scene  # noqa: E402,F401  (the fixture)


@pytest.mark.parametrize("use_network", [False, True])
def test_no_feature_channels_is_allowed(scene, use_network):  # noqa: F811 (the fixture)
    """feature_dim=0 (a geometry + colour map, as SLAM tracking uses): from_blocks must not reshape the empty
    feature tensor with -1; the Gaussians equal the feature_dim=8 ones in everything but the features."""
    cam, T, n, c, depth, rgb = scene
    torch.manual_seed(0)
    p0 = GaussianPredictor(PredictorConfig(stride=4, feature_dim=0))
    out0 = p0.predict_frame(rgb, depth, cam.K, T, use_network=use_network)
    assert out0["features"] is None
    full = p0.from_blocks(*p0.subsample(torch.from_numpy(rgb).permute(2, 0, 1)[None].float() / 255,
                                        torch.from_numpy(depth)[None, None]),
                          torch.from_numpy(cam.K.astype(np.float32))[None],
                          torch.from_numpy(T.astype(np.float32))[None], use_network=use_network)
    M = (120 // 4) * (160 // 4)
    assert tuple(full["features"].shape) == (1, M, 0) and tuple(full["means"].shape) == (1, M, 3)
    p8 = GaussianPredictor(PredictorConfig(stride=4, feature_dim=8))
    out8 = p8.predict_frame(rgb, depth, cam.K, T, use_network=False)
    if not use_network:
        assert len(out0["means"]) == len(out8["means"]) > 0.9 * M
        np.testing.assert_allclose(out0["means"], out8["means"], atol=1e-6)
        np.testing.assert_allclose(out0["sh"], out8["sh"], atol=1e-6)
    else:
        assert len(out0["means"]) > 0.5 * M and np.all(np.isfinite(out0["means"]))
