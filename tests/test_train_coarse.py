"""iglnav train coarse, end to end on one small apartment: the loss is finite, the heads are saved and load as
trained heads the search takes."""
from __future__ import annotations

import math


def test_train_coarse_few_steps_writes_loadable_heads(tmp_path):
    from iglnav_geo.networks.coarse_heads import load_heads
    from iglnav_geo.pipelines.train_coarse import TrainCoarseConfig, run

    out = tmp_path / "heads.pt"
    cfg = TrainCoarseConfig(scenes=(101,), goals_per_scene=2, explore_points=3, explore_yaws=4, steps=4,
                            minutes=10.0, threads=1)
    summary = run(str(out), cfg)
    assert summary["steps"] == 4 and summary["goals"] >= 1
    assert math.isfinite(summary["loss_first"]) and math.isfinite(summary["loss_last"])
    heads = load_heads(str(out), 16)
    assert heads.trained and heads.hparams["feature_dim"] == 16
