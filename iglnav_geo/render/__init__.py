"""Differentiable CPU Gaussian splat renderer: colour, expected depth, alpha; gradients to the pose and Gaussians.

``rasterize`` (functional, gsplat-style), ``pose_refine_photometric`` (pose polish by photometric + depth descent).
Backends: a numba tile kernel (default on CPU), the pure-torch reference, gsplat when CUDA is present.
"""
from iglnav_geo.render.rasterize import rasterize  # noqa: F401
from iglnav_geo.render.refine import RefineConfig, pose_refine_photometric  # noqa: F401
