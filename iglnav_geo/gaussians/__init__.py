"""The Gaussian map: container, 3DGS PLY I/O, incremental map with Open3D voxel hashing."""
