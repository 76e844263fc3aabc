"""Held-out real views of a Gaussian map against the photo, and against an Open3D TSDF colour ray cast of the same
frames in the same run (``iglnav bench map``'s ``held_out_views`` on the validation segment, never tuned on)."""
from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import shared_path

import open3d  # noqa: F401
import torch  # noqa: F401


@pytest.mark.slow
@pytest.mark.shared_data
def test_polished_map_renders_at_least_as_well_as_the_tsdf_on_the_validation_segment():
    """Every 5th of frames 0..99 of 7scenes-redkitchen-300-499 mapped (default map, registered frames), then
    polished (5 epochs); the colour camera rendered at its KinectFusion pose at 6 held-out frames: median PSNR
    and SSIM at least the TSDF's (measured 27.1 dB / 0.843 vs
    24.6 / 0.826; the polish settings were tuned on 0..299),
    and the polish beats the same map unpolished."""
    from iglnav_geo.pipelines.bench_map import view_quality

    r = view_quality(shared_path("7scenes-redkitchen-300-499"),
                     maps=("gaussian_registered", "gaussian_registered_photo", "gaussian_polished"))
    ref, pol = r["reference_tsdf"], r["gaussian_polished"]
    assert pol["psnr_median_db"] >= ref["psnr_median_db"], (pol["psnr_db"], ref["psnr_db"])
    assert pol["ssim_median"] >= ref["ssim_median"], (pol["ssim"], ref["ssim"])
    assert pol["psnr_median_db"] > r["gaussian_registered_photo"]["psnr_median_db"] + 1.0
    assert pol["psnr_median_db"] > r["gaussian_registered"]["psnr_median_db"] + 3.0
    # the polish changes opacities: the rendered depth stays as good as before it (2 mm slack)
    assert pol["depth_error_median_m"] <= r["gaussian_registered_photo"]["depth_error_median_m"] + 0.002
    assert np.isfinite(pol["depth_error_m"]).all()
