"""Mesh extraction: TSDF fusion, marching cubes and cleaning [eval §4]. Lengths are in the units
of the depth maps (the unit-sphere frame during training)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TSDFConfig:
    """Block-sparse TSDF fusion with Open3D's per-voxel rule and its mesh clean-up [eval §4.1].

    Defaults are PGSR's DTU settings except the component filter; ``TSDF_PRESETS`` names PGSR's
    exact protocol and the 2DGS ones."""

    voxel_size: float = 0.002  # PGSR render.py --voxel_size 0.002 (DTU, unit sphere) [eval §4.1]
    sdf_trunc: float = 0.008  # PGSR sdf_trunc = 4 * voxel_size [eval §4.1]
    depth_trunc: float = 5.0  # PGSR --max_depth 5.0; depths beyond are dropped [eval §4.1]
    brick_size: int = 8  # voxels per brick edge (Open3D's Scalable volume uses 16^3 blocks) [eval §4.2]
    chunk_bricks: int = 8  # bricks per marching-cubes chunk edge (64^3 cells per skimage call)
    max_voxels: int = 200_000_000  # refuse to allocate more voxels than this (memory bound)
    level_margin: float = 1e-3  # |tsdf| below this is pushed off the iso-level so vertices sit strictly
    #                             inside grid edges (exact vertex sharing between chunks)
    # Component filter: every edge-connected component of at least 500 faces (SparseRecon's rule).
    # 2DGS/PGSR keep only the largest (num_cluster 1, floor 50; preset "pgsr_dtu"), which deletes
    # whole objects of a multi-object scene [eval §4.1, §4.2]. keep_components = k > 0 keeps the k
    # largest; 0 keeps all that pass the floor.
    keep_components: int = 0
    min_component_faces: int = 500
