"""``iglnav map``'s options -> the :class:`~iglnav_geo.pipelines.map_sequence.MapSequenceConfig` it runs: the
command line over a --config file over a resumed map's settings over the defaults, every value checked before
any work.

    >>> cfg = map_config(options, given={"frames"}, file_cfg=None)
    >>> summary = map_sequence.run(data, out, cfg)
"""
from __future__ import annotations

from pathlib import Path

from iglnav_geo.errors import ConfigError


def map_config(o: dict, given: set, file_cfg=None):
    """``o``: the command's options by parameter name; ``given``: those set on the command line (they win over
    ``file_cfg``, the --config file's MapSequenceConfig)."""
    from iglnav_geo.data.sevenscenes import reader_options
    from iglnav_geo.gaussians.embedding import PillarGridConfig
    from iglnav_geo.gaussians.map import GaussianMapConfig
    from iglnav_geo.pipelines.map_sequence import MapSequenceConfig, resume_settings

    data, frames, poses, keep_lost, fmt = (o[k] for k in ("data", "frames", "poses", "keep_lost", "fmt"))
    voxel, stride, max_gaussians, weights = (o[k] for k in ("voxel", "stride", "max_gaussians", "weights"))
    align, cell, z_bin, resume, polish = (o[k] for k in ("align", "cell", "z_bin", "resume", "polish"))
    registration, calibration, ground_truth = (o[k] for k in ("registration", "calibration", "ground_truth"))
    if file_cfg is not None:  # the file's values stand in for every option not given on the command line
        fm = file_cfg.map
        poses = poses if "poses" in given else file_cfg.poses
        frames = frames if "frames" in given else file_cfg.frames
        keep_lost = keep_lost if "keep_lost" in given else file_cfg.keep_lost
        fmt = fmt if "fmt" in given else file_cfg.format
        resume = resume if "resume" in given else file_cfg.resume
        max_gaussians = max_gaussians if "max_gaussians" in given else fm.max_gaussians
        align = align if "align" in given else fm.align
        polish = polish if "polish" in given else file_cfg.polish_epochs
        registration = registration if "registration" in given else file_cfg.reader.get("registration")
        calibration = calibration if "calibration" in given else file_cfg.reader.get("calibration")
        ground_truth = ground_truth if "ground_truth" in given else file_cfg.reader.get("ground_truth")

    if poses not in ("gt", "kiss-icp", "slam"):
        raise ConfigError(f"unknown pose source '{poses}'", "--poses", "gt, slam or kiss-icp")
    if keep_lost and poses == "gt":
        raise ConfigError("--keep-lost applies to odometry only", "--keep-lost", "--poses kiss-icp or slam")
    for flag, v, ok, exp in (("--voxel", voxel, lambda x: x > 0, "a size > 0 metres"),
                             ("--stride", stride, lambda x: x >= 1, "an integer >= 1"),
                             ("--cell", cell, lambda x: x > 0, "a cell size > 0 metres"),
                             ("--z-bin", z_bin, lambda x: x > 0, "a height bin > 0 metres"),
                             ("--max-gaussians", max_gaussians, lambda x: x >= 1, "an integer >= 1"),
                             ("--polish", polish, lambda x: x >= 0, "a number of epochs >= 0")):
        if v is not None and not ok(v):
            raise ConfigError(f"{flag} is {v:g}", flag, exp)
    if weights is not None and weights.lower() not in ("none", "default"):
        if not Path(weights).is_file():
            raise ConfigError("weights file not found", f"--weights {weights}",
                              "none, default, or a .pt file written by iglnav train gaussians")
        weights = str(Path(weights).resolve())
    base = GaussianMapConfig() if file_cfg is None else file_cfg.map
    if resume:
        saved = resume_settings(resume)["map"]
        if saved:
            base = GaussianMapConfig.from_dict(saved)
    emb = base.embedding
    mcfg = GaussianMapConfig(**{**base.to_dict(), "embedding": PillarGridConfig(
        cell_size=emb.cell_size if cell is None else cell, z_bin=emb.z_bin if z_bin is None else z_bin)})
    mcfg.voxel_size = mcfg.voxel_size if voxel is None else voxel
    mcfg.stride = mcfg.stride if stride is None else stride
    mcfg.weights = mcfg.weights if weights is None else (None if weights.lower() == "none" else weights)
    mcfg.max_gaussians, mcfg.align = max_gaussians, align
    cfg = MapSequenceConfig(frames=frames, poses=poses, format=fmt, resume=resume, keep_lost=keep_lost,
                            polish_epochs=polish,
                            polish_frames=file_cfg.polish_frames if file_cfg is not None else 20,
                            map=mcfg.validate(), reader=reader_options(data, fmt, registration, calibration,
                                                                       ground_truth))
    return cfg
