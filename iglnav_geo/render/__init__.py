"""Differentiable CPU Gaussian splat renderer: colour, expected depth, alpha; gradients to the pose and Gaussians.

``rasterize`` (functional, gsplat-style), ``pose_refine_photometric`` (pose polish by photometric + depth descent).
Backends: numba tile kernels (the default), the pure-torch reference, and gsplat, which ``backend="auto"`` picks
only for CUDA tensors with ``depth_mode="centre"`` (gsplat has no surface depth). Poses are perturbed on the right
with :func:`iglnav_geo.geometry.se3_torch.perturb`, the one SE(3) exponential of the project.
"""
from iglnav_geo.render.rasterize import rasterize  # noqa: F401
from iglnav_geo.render.refine import RefineConfig, pose_refine_photometric  # noqa: F401
