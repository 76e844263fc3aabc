"""The Gaussian map: container, 3DGS PLY I/O, incremental map with Open3D voxel hashing, pillar-grid embedding.

Light to import (numpy only); Open3D and torch load when a map is created or a frame integrated.
"""
from iglnav_geo.gaussians.types import Gaussians, concat, rgb_to_sh0, sh0_to_rgb  # noqa: F401
from iglnav_geo.gaussians.ply import load_ply, save_ply  # noqa: F401
from iglnav_geo.gaussians.embedding import (  # noqa: F401
    PillarGrid,
    PillarGridConfig,
    align_from_gravity,
    estimate_alignment,
    load_embedding,
)
from iglnav_geo.gaussians.map import GaussianMap, GaussianMapConfig  # noqa: F401
