"""Mesh extraction: block-sparse TSDF fusion (Taichi) and marching cubes (scikit-image) [eval §4].

Fusion follows Open3D's per-voxel rule (UniformTSDFVolume / ScalableTSDFVolume): a voxel centre X
projects to the nearest pixel (u, v) of a view; with that pixel's depth d > 0 and the voxel's z-depth
z > 0, the distance along the ray is sdf = (d - z) sqrt(1 + ((u-cx)/fx)^2 + ((v-cy)/fy)^2); if
sdf > -trunc the voxel takes tsdf = min(1, sdf/trunc) into a running average (weight += 1), and
likewise the pixel's colour.

Storage is bricked: the voxel lattice (voxel centre i at (i + 1/2) voxel_size, origin at 0) is cut
into bricks of brick_size^3 voxels and only the bricks that some view's truncation band touches are
allocated. Every view then updates every allocated voxel, so the result equals a dense TSDF restricted
to the allocated bricks (the dense numpy twin in tests/test_mesh.py checks this).

Extraction gathers bricks into chunks with a one-voxel halo, runs marching cubes per chunk and names
each vertex by the grid edge it lies on, so vertices on chunk borders are shared exactly (no seams).
Vertex colours are the trilinear interpolation of the fused colours at the vertex (on an edge: the
linear interpolation between its two voxels, as Open3D does).
Faces in cubes with an unobserved corner (weight 0) are dropped, as Open3D does.
"""


import functools
from dataclasses import dataclass

import numpy as np
import taichi as ti
import trimesh
from scipy.ndimage import map_coordinates
from skimage.measure import marching_cubes

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import TSDFConfig

# The 8 corner offsets of a marching-cubes cell.
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


@dataclass
class TSDFVolume:
    """A fused block-sparse TSDF.

    voxel_size, sdf_trunc: in the units of the depth maps. brick_size: B, voxels per brick edge.
    bricks: (N, 3) int64 brick coordinates; voxel (i, j, k) of brick n has lattice index
        bricks[n] * B + (i, j, k) and its centre at (index + 0.5) * voxel_size.
    tsdf: (N, B, B, B) truncated SDF in [-1, 1] (positive in front of the surface).
    weight: (N, B, B, B) number of views that updated the voxel (0 = unobserved).
    color: (N, B, B, B, 3) running-average RGB in [0, 1], or None when no colours were fused.
    """

    voxel_size: float
    sdf_trunc: float
    brick_size: int
    bricks: np.ndarray
    tsdf: np.ndarray
    weight: np.ndarray
    color: np.ndarray | None

    @property
    def n_voxels(self) -> int:
        return int(self.tsdf.size)

    @property
    def nbytes(self) -> int:
        return int(self.tsdf.nbytes + self.weight.nbytes + (0 if self.color is None else self.color.nbytes))


@functools.lru_cache(maxsize=None)
def _kernels(real):
    """The fusion kernels for one float type (compiled once per process)."""
    vec3 = ti.types.vector(3, real)
    mat3 = ti.types.matrix(3, 3, real)

    @ti.kernel
    def mark_bricks(occupied: ti.types.ndarray(dtype=ti.u8, ndim=3), depth: ti.types.ndarray(dtype=real, ndim=2),
                    lattice_min: ti.types.vector(3, ti.i32), brick_size: ti.i32, voxel: real, trunc: real,
                    n_samples: ti.i32, fx: real, fy: real, cx: real, cy: real, c2w: mat3, centre: vec3):
        # Samples every pixel's ray through its truncation band (spacing <= one voxel) and marks the
        # bricks of the 8 voxels around each sample, so every voxel a band point rounds to is allocated.
        for r, c in ti.ndrange(depth.shape[0], depth.shape[1]):
            d = depth[r, c]
            if d > 0:
                ray = vec3((c - cx) / fx, (r - cy) / fy, 1.0)
                half_band_z = trunc / ray.norm()
                for s in range(n_samples):
                    z = d - half_band_z + 2.0 * half_band_z * s / (n_samples - 1)
                    lattice = (c2w @ (ray * z) + centre) / voxel - 0.5
                    base = ti.floor(lattice, ti.i32)
                    for o in ti.static(ti.grouped(ti.ndrange(2, 2, 2))):
                        brick = ti.floor((base + o) / brick_size, ti.i32) - lattice_min
                        if (0 <= brick[0] < occupied.shape[0] and 0 <= brick[1] < occupied.shape[1]
                                and 0 <= brick[2] < occupied.shape[2]):
                            occupied[brick[0], brick[1], brick[2]] = ti.cast(1, ti.u8)

    @ti.kernel
    def integrate_view(tsdf: ti.types.ndarray(dtype=real, ndim=2), weight: ti.types.ndarray(dtype=real, ndim=2),
                       color: ti.types.ndarray(dtype=real, ndim=3), bricks: ti.types.ndarray(dtype=ti.i32, ndim=2),
                       depth: ti.types.ndarray(dtype=real, ndim=2), image: ti.types.ndarray(dtype=real, ndim=3),
                       use_color: ti.i32, brick_size: ti.i32, voxel: real, trunc: real,
                       fx: real, fy: real, cx: real, cy: real, w2c: mat3, t: vec3):
        height, width = depth.shape[0], depth.shape[1]
        for n, v in ti.ndrange(tsdf.shape[0], tsdf.shape[1]):
            local = ti.Vector([v // (brick_size * brick_size), (v // brick_size) % brick_size, v % brick_size])
            index = ti.Vector([bricks[n, 0], bricks[n, 1], bricks[n, 2]]) * brick_size + local
            Xc = w2c @ ((index + 0.5) * voxel) + t
            z = Xc[2]
            if z > 0:
                u = ti.floor(fx * Xc[0] / z + cx + 0.5, ti.i32)  # nearest pixel (Open3D)
                w = ti.floor(fy * Xc[1] / z + cy + 0.5, ti.i32)
                if 0 <= u < width and 0 <= w < height:
                    d = depth[w, u]
                    if d > 0:
                        ray_length = ti.sqrt(1.0 + ((u - cx) / fx) ** 2 + ((w - cy) / fy) ** 2)
                        sdf = (d - z) * ray_length
                        if sdf > -trunc:
                            old = weight[n, v]
                            tsdf[n, v] = (tsdf[n, v] * old + ti.min(1.0, sdf / trunc)) / (old + 1.0)
                            if use_color:
                                for ch in ti.static(range(3)):
                                    color[n, v, ch] = (color[n, v, ch] * old + image[w, u, ch]) / (old + 1.0)
                            weight[n, v] = old + 1.0

    return mark_bricks, integrate_view


def _prepared_depth(depth, camera: Camera, mask, cfg: TSDFConfig, index: int) -> np.ndarray:
    """The depth map that is integrated: 0 (= no measurement) outside the mask and beyond depth_trunc."""
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != (camera.height, camera.width):
        raise ValueError(f"depth {index} has shape {depth.shape}, camera {camera.name!r} expects "
                         f"{(camera.height, camera.width)}")
    if not np.all(np.isfinite(depth)):
        raise ValueError(f"depth {index} contains NaN or inf")
    depth = np.where((depth > 0) & (depth <= cfg.depth_trunc), depth, 0.0)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise ValueError(f"mask {index} has shape {mask.shape}, depth has {depth.shape}")
        depth = np.where(mask.astype(bool), depth, 0.0)
    return depth


def _band_bounds(depths, cameras, cfg: TSDFConfig) -> tuple[np.ndarray, np.ndarray]:
    """Lattice-index bounds (min, max) of all truncation bands, one voxel of margin."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for depth, cam in zip(depths, cameras):
        valid = depth > 0
        if not valid.any():
            continue
        rays = cam.pixel_rays()[valid]
        half_band = cfg.sdf_trunc / np.linalg.norm(rays, axis=1)
        for z in (depth[valid] - half_band, depth[valid] + half_band):
            X = (rays * z[:, None] - cam.t) @ cam.R
            lo, hi = np.minimum(lo, X.min(axis=0)), np.maximum(hi, X.max(axis=0))
    if not np.all(np.isfinite(lo)):
        raise ValueError("fuse_tsdf: no view has a valid depth (all zero, masked out or beyond depth_trunc)")
    return np.floor(lo / cfg.voxel_size - 0.5).astype(np.int64) - 1, np.floor(hi / cfg.voxel_size - 0.5).astype(np.int64) + 1


def fuse_tsdf(depths, cameras, colors=None, masks=None, cfg: TSDFConfig = TSDFConfig()) -> TSDFVolume:
    """Fuse depth maps into a block-sparse TSDF with Open3D's integration rule.

    depths: list of (H, W) z-depth maps in the cameras' units (0 = no measurement).
    cameras: list of Camera (same length). colors: list of (H, W, 3) RGB in [0, 1], or None.
    masks: list of (H, W) bool (depth outside is ignored), or None.
    cfg: voxel_size, sdf_trunc, depth_trunc (same units), brick_size, max_voxels.
    Returns a TSDFVolume; raises ValueError when more than cfg.max_voxels voxels would be allocated.
    """
    if len(depths) != len(cameras) or len(depths) == 0:
        raise ValueError(f"fuse_tsdf: {len(depths)} depth maps for {len(cameras)} cameras")
    for name, items in (("colors", colors), ("masks", masks)):
        if items is not None and len(items) != len(cameras):
            raise ValueError(f"fuse_tsdf: {len(items)} {name} for {len(cameras)} cameras")
    if not (cfg.voxel_size > 0 and cfg.sdf_trunc > 0 and cfg.brick_size >= 2):
        raise ValueError(f"fuse_tsdf: bad settings voxel_size={cfg.voxel_size}, sdf_trunc={cfg.sdf_trunc}, "
                         f"brick_size={cfg.brick_size}")
    real = arch.settings().real
    np_real = arch.settings().np_real
    mark_bricks, integrate_view = _kernels(real)
    B = cfg.brick_size
    depths = [_prepared_depth(d, c, None if masks is None else masks[i], cfg, i)
              for i, (d, c) in enumerate(zip(depths, cameras))]

    lo, hi = _band_bounds(depths, cameras, cfg)
    brick_lo, brick_hi = lo // B, hi // B
    lattice_shape = tuple(int(s) for s in brick_hi - brick_lo + 1)
    # The brick-occupancy table is dense (one byte per brick of the bands' bounding box): bound it too.
    if np.prod(lattice_shape, dtype=np.float64) > cfg.max_voxels:
        raise ValueError(f"fuse_tsdf: the truncation bands span {lattice_shape} bricks of {B}^3 voxels; "
                         f"lower depth_trunc or use masks (max_voxels={cfg.max_voxels})")
    occupied = ti.ndarray(ti.u8, shape=lattice_shape)
    occupied.from_numpy(np.zeros(lattice_shape, np.uint8))  # (ndarray.fill(0) warns: its value is an i32)
    n_samples = int(np.ceil(2.0 * cfg.sdf_trunc / cfg.voxel_size)) + 1
    for depth, cam in zip(depths, cameras):
        mark_bricks(occupied, depth.astype(np_real), ti.Vector(brick_lo.astype(np.int32).tolist(), dt=ti.i32), B,
                    cfg.voxel_size, cfg.sdf_trunc, n_samples, cam.fx, cam.fy, cam.cx, cam.cy,
                    ti.Matrix(cam.R.T.tolist()), ti.Vector(cam.center.tolist()))
    bricks = np.argwhere(occupied.to_numpy() > 0) + brick_lo
    del occupied
    if len(bricks) * B**3 > cfg.max_voxels:
        raise ValueError(f"fuse_tsdf: {len(bricks)} bricks ({len(bricks) * B**3} voxels) exceed "
                         f"max_voxels={cfg.max_voxels}; use a coarser voxel_size or masks")

    n = len(bricks)
    tsdf = ti.ndarray(real, shape=(n, B**3))
    weight = ti.ndarray(real, shape=(n, B**3))
    tsdf.fill(1.0)
    weight.fill(0.0)
    use_color = colors is not None
    color = ti.ndarray(real, shape=(n, B**3, 3) if use_color else (1, 1, 3))
    color.fill(0.0)
    bricks_ti = ti.ndarray(ti.i32, shape=(n, 3))
    bricks_ti.from_numpy(bricks.astype(np.int32))
    no_image = np.zeros((1, 1, 3), dtype=np_real)
    for i, (depth, cam) in enumerate(zip(depths, cameras)):
        image = no_image
        if use_color:
            image = np.asarray(colors[i], dtype=np_real)
            if image.shape != (cam.height, cam.width, 3):
                raise ValueError(f"color {i} has shape {image.shape}, expected {(cam.height, cam.width, 3)}")
        integrate_view(tsdf, weight, color, bricks_ti, depth.astype(np_real), image, int(use_color), B,
                       cfg.voxel_size, cfg.sdf_trunc, cam.fx, cam.fy, cam.cx, cam.cy,
                       ti.Matrix(cam.R.tolist()), ti.Vector(cam.t.tolist()))
    shape = (n, B, B, B)
    return TSDFVolume(voxel_size=cfg.voxel_size, sdf_trunc=cfg.sdf_trunc, brick_size=B, bricks=bricks,
                      tsdf=tsdf.to_numpy().reshape(shape), weight=weight.to_numpy().reshape(shape),
                      color=color.to_numpy().reshape(shape + (3,)) if use_color else None)


def _chunk_arrays(volume: TSDFVolume, lookup: np.ndarray, chunk: np.ndarray, cb: int):
    """Dense (cb*B + 1)^3 tsdf / weight / colour of one chunk and its +1 halo (missing bricks: weight 0)."""
    B = volume.brick_size
    ids = lookup[chunk[0] * cb: chunk[0] * cb + cb + 1, chunk[1] * cb: chunk[1] * cb + cb + 1,
                 chunk[2] * cb: chunk[2] * cb + cb + 1]
    n = cb * B + 1

    def gather(values, fill):
        per_brick = np.where((ids >= 0).reshape(ids.shape + (1,) * (values.ndim - 1)),
                             values[np.maximum(ids, 0)], fill)  # (cb+1,)^3 + (B, B, B) [+ (3,)]
        dense = per_brick.transpose((0, 3, 1, 4, 2, 5) + tuple(range(6, per_brick.ndim)))
        dense = dense.reshape(((cb + 1) * B,) * 3 + values.shape[4:])
        return dense[:n, :n, :n]

    color = None if volume.color is None else gather(volume.color, 0.0)
    return gather(volume.tsdf, 1.0), gather(volume.weight, 0.0), color


def _lookup_table(volume: TSDFVolume, cb: int) -> tuple[np.ndarray, np.ndarray]:
    """Dense brick-index table (-1 = not allocated) padded to whole chunks plus a halo, and its origin."""
    origin = volume.bricks.min(axis=0)
    rel = volume.bricks - origin
    shape = (rel.max(axis=0) // cb + 1) * cb + 1
    lookup = np.full(shape, -1, dtype=np.int32)
    lookup[rel[:, 0], rel[:, 1], rel[:, 2]] = np.arange(len(rel))
    return lookup, origin


def _vertex_keys(verts: np.ndarray, vol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact positions (chunk voxel units, float64) and identity keys (x, y, z, kind) of skimage vertices.

    A vertex on a grid edge (two whole coordinates; the third is >= level_margin/2 from them) is
    named by the edge's lower voxel and axis (kind 0-2) and placed at t = v0 / (v0 - v1) recomputed in
    float64, so chunks sharing the edge produce the same vertex. Lewiner's extra vertex inside a cube
    (kind 3, ambiguous cases) belongs to that cube alone and keeps skimage's position.
    """
    off_grid = np.abs(verts - np.round(verts))
    on_edge = np.sort(off_grid, axis=1)[:, 1] < 1e-4
    axis = np.argmax(off_grid, axis=1)
    lower = np.floor(verts).astype(np.int64)
    lower[on_edge] = np.round(verts[on_edge]).astype(np.int64)
    rows = np.flatnonzero(on_edge)
    lower[rows, axis[rows]] = np.floor(verts[rows, axis[rows]]).astype(np.int64)
    upper = lower[rows].copy()
    upper[np.arange(len(rows)), axis[rows]] += 1
    v0, v1 = vol[tuple(lower[rows].T)].astype(np.float64), vol[tuple(upper.T)].astype(np.float64)
    local = verts.astype(np.float64)
    local[rows] = lower[rows]
    local[rows, axis[rows]] += v0 / (v0 - v1)
    kind = np.where(on_edge, axis, 3)
    return local, np.column_stack([lower, kind])


def triangle_cells(verts: np.ndarray, tris: np.ndarray, n_cells: tuple) -> np.ndarray:
    """(T, 3) int index of the marching-cubes cell of each triangle (verts (V, 3) in voxel units,
    tris (T, 3), n_cells the cell grid's shape): the floor of its centroid. A triangle that lies in
    a cell face (every vertex on an edge of that face) has an integer coordinate there and is
    shared by the two cells; on the grid's upper boundary only the lower one exists, so clip."""
    cell = np.floor(verts[tris].mean(axis=1)).astype(np.int64)
    return np.minimum(cell, np.asarray(n_cells, dtype=np.int64) - 1)


def mesh_from_tsdf(volume: TSDFVolume, cfg: TSDFConfig = TSDFConfig()) -> trimesh.Trimesh:
    """Marching cubes of the TSDF's zero level, then the component filter.

    Returns a trimesh.Trimesh in the volume's units (outward face winding, vertex colours when the
    volume has colour). Faces of cells with an unobserved corner are dropped; vertices on grid edges
    shared by chunks are merged exactly. Components: see ``filter_components`` (cfg.keep_components,
    cfg.min_component_faces).
    """
    B, cb = volume.brick_size, cfg.chunk_bricks
    lookup, origin = _lookup_table(volume, cb)
    chunks = np.unique((volume.bricks - origin) // cb, axis=0)
    keys, positions, faces, colors = [], [], [], []
    n_vertices = 0
    for chunk in chunks:
        tsdf, weight, color = _chunk_arrays(volume, lookup, chunk, cb)
        observed = weight > 0
        # Values are pushed off the level by level_margin, so t in [margin/2, 1 - margin/2] on every
        # edge and each vertex is named by its edge without float ambiguity.
        vol = np.where(observed, np.where(tsdf < 0, np.minimum(tsdf, -cfg.level_margin),
                                          np.maximum(tsdf, cfg.level_margin)), 1.0).astype(np.float32)
        if not (vol.min() < 0 < vol.max()):
            continue
        cell_observed = np.ones(tuple(s - 1 for s in vol.shape), dtype=bool)
        for o in _CORNERS:
            cell_observed &= observed[o[0]: o[0] + vol.shape[0] - 1, o[1]: o[1] + vol.shape[1] - 1,
                                      o[2]: o[2] + vol.shape[2] - 1]
        verts, tris, _, _ = marching_cubes(vol, 0.0)
        cell = triangle_cells(verts, tris, cell_observed.shape)
        tris = tris[cell_observed[cell[:, 0], cell[:, 1], cell[:, 2]]]
        if len(tris) == 0:
            continue
        local, key = _vertex_keys(verts, vol)
        keys.append(key + np.append((origin + chunk * cb) * B, 0))
        positions.append(local + (origin + chunk * cb) * B)
        if color is not None:
            colors.append(np.stack([map_coordinates(color[..., ch], local.T, order=1) for ch in range(3)], axis=1))
        faces.append(tris + n_vertices)
        n_vertices += len(verts)
    if not faces:
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), process=False)
    keys, faces = np.concatenate(keys), np.concatenate(faces)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    vertices = (np.concatenate(positions)[first] + 0.5) * volume.voxel_size
    vertex_colors = None
    if colors:
        rgb = np.clip(np.concatenate(colors)[first], 0.0, 1.0)
        vertex_colors = np.round(rgb * 255).astype(np.uint8)
    mesh = trimesh.Trimesh(vertices, inverse[faces], vertex_colors=vertex_colors, process=False)
    mesh.remove_unreferenced_vertices()
    return filter_components(mesh, cfg.keep_components, cfg.min_component_faces)


def filter_components(mesh: trimesh.Trimesh, keep: int, min_faces: int) -> trimesh.Trimesh:
    """Keep the edge-connected components with >= max(min_faces, size of the keep-th largest) faces
    (Open3D post_process_mesh as 2DGS/PGSR use it); keep = 0 keeps every component >= min_faces."""
    if len(mesh.faces) == 0:
        return mesh
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, node_count=len(mesh.faces))
    sizes = np.bincount(labels)
    threshold = min_faces
    if keep > 0:
        threshold = max(threshold, np.sort(sizes)[::-1][min(keep, len(sizes)) - 1])
    out = mesh.copy()
    out.update_faces(sizes[labels] >= threshold)
    out.remove_unreferenced_vertices()
    return out


def mesh_to_world(mesh: trimesh.Trimesh, scale_mat: np.ndarray) -> trimesh.Trimesh:
    """The mesh mapped from the unit-sphere frame to world units: x_world = scale_mat @ [x, 1]
    (for DTU: v * scale_mat[0, 0] + scale_mat[:3, 3], millimetres). Faces and colours are kept."""
    scale_mat = np.asarray(scale_mat, dtype=np.float64)
    if scale_mat.shape != (4, 4):
        raise ValueError(f"mesh_to_world: scale_mat has shape {scale_mat.shape}, expected (4, 4)")
    out = mesh.copy()
    out.vertices = np.asarray(mesh.vertices) @ scale_mat[:3, :3].T + scale_mat[:3, 3]
    return out
