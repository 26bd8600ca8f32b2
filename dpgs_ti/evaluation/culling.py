"""Mesh culling protocols applied before the DTU evaluation [eval §1.3].

Each protocol takes the mesh in world millimetres, the input views' cameras (world mm) and their
(H, W) bool masks, and returns the culled mesh (still in mm):

* ``none``: the mesh unchanged (PGSR's evaluate_single_scene default).
* ``fatesgs`` (the 2DGS / FatesGS rule): masks dilated by disk(24); a vertex survives if in every
  view it projects inside the dilated mask or outside the image; a face survives if its three
  vertices do. Culled vertices go, the others stay even when no face is left on them (as in the
  reference, where those vertices still enter the DTU sampling).
* ``sparserecon`` (SparseRecon's script/eval_dtu/clean_and_eval_mesh.py): masks dilated with an
  11 px ellipse; a vertex survives if inside the dilated mask in >= 2 views (outside the image
  counts as outside, see ``sparserecon_inside``), a face if its three vertices do; for the scans it
  lists, the largest component only; a face survives if it is the first hit of a ray through some
  dilated-mask pixel of some view (a z-buffer with face ids at the pixel centres, in Taichi, stands in
  for pyembree); components of 500 faces or fewer are removed.
"""

import functools

import cv2
import numpy as np
import taichi as ti
import trimesh
from skimage.morphology import disk

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import CullConfig
from dpgs_ti.mesh import filter_components


def _check_views(cameras, masks, protocol: str):
    if cameras is None or masks is None or len(cameras) == 0:
        raise ValueError(f"culling protocol {protocol!r} needs the input views' cameras and masks "
                         f"(give --data SCENE on the command line)")
    if len(cameras) != len(masks):
        raise ValueError(f"culling protocol {protocol!r}: {len(cameras)} cameras but {len(masks)} masks")
    for i, (cam, mask) in enumerate(zip(cameras, masks)):
        if mask is None:
            raise ValueError(f"culling protocol {protocol!r}: view {i} ({cam.name!r}) has no mask")
        if np.asarray(mask).shape != (cam.height, cam.width):
            raise ValueError(f"culling protocol {protocol!r}: mask {i} has shape {np.asarray(mask).shape}, "
                             f"camera {cam.name!r} is {cam.width}x{cam.height}")


def _submesh(mesh: trimesh.Trimesh, vertex_keep: np.ndarray, face_keep: np.ndarray) -> trimesh.Trimesh:
    """Vertices where vertex_keep, faces where face_keep (all their vertices must be kept)."""
    new_index = np.cumsum(vertex_keep) - 1
    faces = new_index[mesh.faces[face_keep]]
    colors = None
    if mesh.visual.kind == "vertex":
        colors = mesh.visual.vertex_colors[vertex_keep]
    return trimesh.Trimesh(mesh.vertices[vertex_keep], faces, vertex_colors=colors, process=False)


def cull_none(mesh_world_mm, cameras=None, masks=None, scan=None, cfg: CullConfig = CullConfig()):
    """No culling (PGSR's default)."""
    return mesh_world_mm


def cull_fatesgs(mesh_world_mm, cameras, masks, scan=None, cfg: CullConfig = CullConfig()):
    """The 2DGS / FatesGS rule (see the module docstring). mesh: world mm; cameras: world mm."""
    _check_views(cameras, masks, "fatesgs")
    vertices = np.asarray(mesh_world_mm.vertices, dtype=np.float64)
    keep = np.ones(len(vertices), dtype=bool)
    footprint = disk(cfg.fatesgs_disk_radius).astype(np.uint8)
    for cam, mask in zip(cameras, masks):
        # cv2.dilate with skimage's disk(24) is skimage's binary_dilation(mask, disk(24)), only faster.
        dilated = cv2.dilate(np.asarray(mask).astype(np.uint8), footprint) > 0
        cam_points = vertices @ cam.P[:, :3].T + cam.P[:, 3]
        pix = cam_points[:, :2] / (cam_points[:, 2:] + 1e-6)
        # grid_sample(align_corners=True) on coordinates normalised by (W-1, H-1): strictly inside
        # (0, W-1) x (0, H-1) samples the nearest pixel, anything else counts as "outside the image".
        inside = (pix[:, 0] > 0) & (pix[:, 0] < cam.width - 1) & (pix[:, 1] > 0) & (pix[:, 1] < cam.height - 1)
        u = np.rint(np.where(inside, pix[:, 0], 0)).astype(np.int64)
        v = np.rint(np.where(inside, pix[:, 1], 0)).astype(np.int64)
        keep &= ~inside | dilated[v, u]
    return _submesh(mesh_world_mm, keep, keep[mesh_world_mm.faces].all(axis=1))


@functools.lru_cache(maxsize=None)
def _raster_kernels():
    arch.settings()  # starts Taichi with the defaults if nothing started it yet
    vec3 = ti.types.vector(3, ti.f64)
    mat3 = ti.types.matrix(3, 3, ti.f64)

    @ti.func
    def screen_triangle(verts: ti.template(), faces: ti.template(), f, w2c, t, fx, fy, cx, cy):
        a = w2c @ vec3(verts[faces[f, 0], 0], verts[faces[f, 0], 1], verts[faces[f, 0], 2]) + t
        b = w2c @ vec3(verts[faces[f, 1], 0], verts[faces[f, 1], 1], verts[faces[f, 1], 2]) + t
        c = w2c @ vec3(verts[faces[f, 2], 0], verts[faces[f, 2], 1], verts[faces[f, 2], 2]) + t
        za, zb, zc = a[2], b[2], c[2]
        pa = ti.Vector([fx * a[0] / za + cx, fy * a[1] / za + cy])
        pb = ti.Vector([fx * b[0] / zb + cx, fy * b[1] / zb + cy])
        pc = ti.Vector([fx * c[0] / zc + cx, fy * c[1] / zc + cy])
        return pa, pb, pc, vec3(za, zb, zc)

    @ti.func
    def cover(pa, pb, pc, zs, x, y):
        """Depth of the triangle at pixel centre (x, y), or -1 when it does not cover it."""
        area = (pb[0] - pa[0]) * (pc[1] - pa[1]) - (pb[1] - pa[1]) * (pc[0] - pa[0])
        w0 = (pb[0] - x) * (pc[1] - y) - (pb[1] - y) * (pc[0] - x)
        w1 = (pc[0] - x) * (pa[1] - y) - (pc[1] - y) * (pa[0] - x)
        w2 = (pa[0] - x) * (pb[1] - y) - (pa[1] - y) * (pb[0] - x)
        depth = -1.0
        if area != 0:
            b0, b1, b2 = w0 / area, w1 / area, w2 / area
            if b0 >= 0 and b1 >= 0 and b2 >= 0:
                depth = 1.0 / (b0 / zs[0] + b1 / zs[1] + b2 / zs[2])  # perspective-correct z
        return depth

    @ti.func
    def pixel_box(pa, pb, pc, height, width):
        """Inclusive pixel-centre bounds of a screen triangle, clipped to the image."""
        x0 = ti.max(ti.ceil(ti.min(pa[0], pb[0], pc[0]), ti.i32), 0)
        x1 = ti.min(ti.floor(ti.max(pa[0], pb[0], pc[0]), ti.i32), width - 1)
        y0 = ti.max(ti.ceil(ti.min(pa[1], pb[1], pc[1]), ti.i32), 0)
        y1 = ti.min(ti.floor(ti.max(pa[1], pb[1], pc[1]), ti.i32), height - 1)
        return x0, x1, y0, y1

    @ti.kernel
    def depth_pass(verts: ti.types.ndarray(dtype=ti.f64, ndim=2), faces: ti.types.ndarray(dtype=ti.i64, ndim=2),
                   zbuffer: ti.types.ndarray(dtype=ti.f64, ndim=2), w2c: mat3, t: vec3,
                   fx: ti.f64, fy: ti.f64, cx: ti.f64, cy: ti.f64, near: ti.f64):
        for f in range(faces.shape[0]):
            pa, pb, pc, zs = screen_triangle(verts, faces, f, w2c, t, fx, fy, cx, cy)
            if zs.min() > near:
                x0, x1, y0, y1 = pixel_box(pa, pb, pc, zbuffer.shape[0], zbuffer.shape[1])
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        depth = cover(pa, pb, pc, zs, ti.f64(x), ti.f64(y))
                        if depth > 0:
                            ti.atomic_min(zbuffer[y, x], depth)

    @ti.kernel
    def id_pass(verts: ti.types.ndarray(dtype=ti.f64, ndim=2), faces: ti.types.ndarray(dtype=ti.i64, ndim=2),
                zbuffer: ti.types.ndarray(dtype=ti.f64, ndim=2), face_id: ti.types.ndarray(dtype=ti.i64, ndim=2),
                w2c: mat3, t: vec3, fx: ti.f64, fy: ti.f64, cx: ti.f64, cy: ti.f64, near: ti.f64):
        for f in range(faces.shape[0]):
            pa, pb, pc, zs = screen_triangle(verts, faces, f, w2c, t, fx, fy, cx, cy)
            if zs.min() > near:
                x0, x1, y0, y1 = pixel_box(pa, pb, pc, zbuffer.shape[0], zbuffer.shape[1])
                for y in range(y0, y1 + 1):
                    for x in range(x0, x1 + 1):
                        if cover(pa, pb, pc, zs, ti.f64(x), ti.f64(y)) == zbuffer[y, x]:
                            ti.atomic_max(face_id[y, x], f)  # ties: the larger id, deterministically

    return depth_pass, id_pass


def first_hit_faces(vertices: np.ndarray, faces: np.ndarray, cam: Camera) -> np.ndarray:
    """(H, W) int64 id of the face first hit by the ray through each pixel centre (-1 = none).

    vertices: (V, 3) world points; faces: (F, 3). Faces with a vertex closer than cam.near are skipped.
    """
    depth_pass, id_pass = _raster_kernels()
    verts = np.ascontiguousarray(vertices, dtype=np.float64)
    tris = np.ascontiguousarray(faces, dtype=np.int64)
    zbuffer = np.full((cam.height, cam.width), np.inf)
    face_id = np.full((cam.height, cam.width), -1, dtype=np.int64)
    args = (ti.Matrix(cam.R.tolist(), dt=ti.f64), ti.Vector(cam.t.tolist(), dt=ti.f64),
            cam.fx, cam.fy, cam.cx, cam.cy, cam.near)
    depth_pass(verts, tris, zbuffer, *args)
    id_pass(verts, tris, zbuffer, face_id, *args)
    return face_id


def sparserecon_inside(vertices: np.ndarray, cam: Camera, dilated: np.ndarray) -> np.ndarray:
    """(V,) bool: the vertex lands in the dilated mask, with SparseRecon's lookup: the pixel is
    round(P X) + 1 in the mask padded by a ring of ones, counted only for padded coordinates in
    [0, W] x [0, H] (so the row/column just before the image counts as inside, the one after it not)."""
    cam_points = np.asarray(vertices, dtype=np.float64) @ cam.P[:, :3].T + cam.P[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        pix = np.nan_to_num(np.rint(cam_points[:, :2] / cam_points[:, 2:]), nan=-9, posinf=-9, neginf=-9)
    pix = np.clip(pix, -9, 2**30).astype(np.int64) + 1
    padded = np.pad(dilated, 1, constant_values=True)
    in_range = (pix[:, 0] >= 0) & (pix[:, 0] <= cam.width) & (pix[:, 1] >= 0) & (pix[:, 1] <= cam.height)
    return in_range & padded[np.clip(pix[:, 1], 0, cam.height + 1), np.clip(pix[:, 0], 0, cam.width + 1)]


def cull_sparserecon(mesh_world_mm, cameras, masks, scan=None, cfg: CullConfig = CullConfig()):
    """SparseRecon's clean_and_eval_mesh (see the module docstring), in its order: mask votes,
    largest component for the listed scans, first-hit visibility, components. mesh/cameras: world mm."""
    _check_views(cameras, masks, "sparserecon")
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.sparserecon_kernel, cfg.sparserecon_kernel))
    dilated = [cv2.dilate(np.asarray(m).astype(np.uint8), kernel, iterations=1) > 0 for m in masks]
    votes = sum(sparserecon_inside(mesh_world_mm.vertices, cam, d).astype(np.int64) for cam, d in zip(cameras, dilated))
    keep = votes >= cfg.sparserecon_min_views
    mesh = _submesh(mesh_world_mm, keep, keep[mesh_world_mm.faces].all(axis=1))
    if scan is not None and int(scan) in cfg.sparserecon_largest_first_scans:
        mesh = filter_components(mesh, keep=1, min_faces=0)
    hits = np.concatenate([first_hit_faces(mesh.vertices, mesh.faces, cam)[d] for cam, d in zip(cameras, dilated)])
    # The reference keeps np.unique(hits)[1:]: meant to drop the miss marker -1, it drops the
    # smallest face id instead when every ray hits. Reproduced.
    visible = np.zeros(len(mesh.faces), dtype=bool)
    visible[np.unique(hits)[1:]] = True
    mesh = _submesh(mesh, np.ones(len(mesh.vertices), dtype=bool), visible)
    # connected_components(min_len=500) then split() keeping > 500 faces: more than 500 survive.
    return filter_components(mesh, keep=0, min_faces=cfg.sparserecon_min_faces + 1)


PROTOCOLS = {"none": cull_none, "fatesgs": cull_fatesgs, "sparserecon": cull_sparserecon}


def cull(mesh_world_mm, protocol: str, cameras=None, masks=None, scan=None, cfg: CullConfig = CullConfig()):
    """Apply a named culling protocol ('none' | 'fatesgs' | 'sparserecon')."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown culling protocol {protocol!r} (known: {', '.join(PROTOCOLS)})")
    return PROTOCOLS[protocol](mesh_world_mm, cameras=cameras, masks=masks, scan=scan, cfg=cfg)
