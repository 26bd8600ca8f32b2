"""A Taichi triangle-mesh rasterizer: z-buffer, per-pixel face id, barycentrics, GT depth/normals, shading.

Two passes per view, each one compiled kernel reused for every view and every scene (all
buffers are ndarrays, so a new mesh or image size does not recompile):

1. ``closest_face_pass``  parallel over triangles: project, clip the bounding box to the image,
                    test the pixel centres (i, j) with edge functions, perspective-correct z, and
                    ``atomic_min`` of the 64-bit key (float32 bits of z) << 32 | face id: the
                    z-buffer and the face id in one atomic (positive floats order like their bits;
                    ties go to the lowest id). Needs 64-bit atomics (tested on the CPU backend).
2. ``surface_pass`` parallel over pixels: intersect the pixel ray with the winning triangle exactly
                    (Moller-Trumbore in camera space), which gives z-depth, barycentrics, the world
                    position and the camera-facing normal; then the Lambert + Blinn-Phong colour of
                    the solid albedo (texture.py).

Conventions are the project's (dpgs_ti/camera.py): OpenCV axes, world-to-camera poses, pixel
(i, j) centre at (i, j), z-depth, camera-space normals facing the camera. Triangles with a vertex
closer than the near plane are dropped (the synthetic rigs keep all geometry far in front).
"""


from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from scenes.synthetic.texture import MATERIAL_WIDTH, solid_albedo

NO_FACE = -1
_UNCLAIMED = np.iinfo(np.uint64).max
_FACE_BITS = 0xFFFFFFFF
# Pixels exactly on a shared edge must not fall between both triangles: accept barycentrics down
# to -1e-6 (the z-test, then the lowest id, decides between the two claimants).
_EDGE_SLACK = 1e-6
CAMERA_WIDTH = 17  # R (9, row-major), t (3), fx, fy, cx, cy, near


def camera_row(camera: Camera) -> np.ndarray:
    """The (17,) parameter vector that the kernels read for one camera."""
    return np.concatenate([camera.R.reshape(-1), camera.t,
                           [camera.fx, camera.fy, camera.cx, camera.cy, camera.near]])


@ti.func
def to_camera_frame(v, cam):
    return ti.Vector([cam[0] * v[0] + cam[1] * v[1] + cam[2] * v[2] + cam[9],
                      cam[3] * v[0] + cam[4] * v[1] + cam[5] * v[2] + cam[10],
                      cam[6] * v[0] + cam[7] * v[1] + cam[8] * v[2] + cam[11]])


@lru_cache(maxsize=None)
def _kernels(real):
    vec3 = ti.types.vector(3, real)
    cam_t = ti.types.vector(CAMERA_WIDTH, real)

    @ti.func
    def load_camera(cams: ti.types.ndarray(), view: ti.i32):
        cam = cam_t(0.0)
        for k in ti.static(range(CAMERA_WIDTH)):
            cam[k] = cams[view, k]
        return cam

    @ti.func
    def vertex(verts: ti.types.ndarray(), index: ti.i32):
        return vec3(verts[index, 0], verts[index, 1], verts[index, 2])

    @ti.func
    def screen_triangle(verts: ti.types.ndarray(), faces: ti.types.ndarray(), f: ti.i32, cam):
        """Pixel coordinates (x, y), the z of the 3 vertices and whether all are past the near plane."""
        xs, ys, zs = vec3(0.0), vec3(0.0), vec3(0.0)
        in_front = 1
        for k in ti.static(range(3)):
            pc = to_camera_frame(vertex(verts, faces[f, k]), cam)
            zs[k] = pc[2]
            if pc[2] < cam[16]:
                in_front = 0
            else:
                xs[k] = cam[12] * pc[0] / pc[2] + cam[14]
                ys[k] = cam[13] * pc[1] / pc[2] + cam[15]
        return xs, ys, zs, in_front

    @ti.func
    def covered_depth(xs, ys, zs, area, px, py):
        """Perspective-correct z at pixel centre (px, py), or 0 if the centre is outside the triangle."""
        w0 = ((xs[1] - px) * (ys[2] - py) - (xs[2] - px) * (ys[1] - py)) / area
        w1 = ((xs[2] - px) * (ys[0] - py) - (xs[0] - px) * (ys[2] - py)) / area
        w2 = 1.0 - w0 - w1
        z = 0.0 * area
        if w0 >= -_EDGE_SLACK and w1 >= -_EDGE_SLACK and w2 >= -_EDGE_SLACK:
            z = 1.0 / (w0 / zs[0] + w1 / zs[1] + w2 / zs[2])
        return z

    @ti.func
    def pixel_box(xs, ys, width: ti.i32, height: ti.i32):
        i0 = ti.max(0, ti.cast(ti.ceil(ti.min(xs[0], xs[1], xs[2])), ti.i32))
        i1 = ti.min(width - 1, ti.cast(ti.floor(ti.max(xs[0], xs[1], xs[2])), ti.i32))
        j0 = ti.max(0, ti.cast(ti.ceil(ti.min(ys[0], ys[1], ys[2])), ti.i32))
        j1 = ti.min(height - 1, ti.cast(ti.floor(ti.max(ys[0], ys[1], ys[2])), ti.i32))
        return i0, i1, j0, j1

    @ti.kernel
    def closest_face_pass(verts: ti.types.ndarray(), faces: ti.types.ndarray(), cams: ti.types.ndarray(),
                          view: ti.i32, closest: ti.types.ndarray()):
        """closest[j, i]: min over covering faces of (float32 bits of z) << 32 | face id."""
        cam = load_camera(cams, view)
        for f in range(faces.shape[0]):
            xs, ys, zs, in_front = screen_triangle(verts, faces, f, cam)
            area = (xs[1] - xs[0]) * (ys[2] - ys[0]) - (xs[2] - xs[0]) * (ys[1] - ys[0])
            if in_front == 1 and area != 0.0:
                i0, i1, j0, j1 = pixel_box(xs, ys, closest.shape[1], closest.shape[0])
                for j in range(j0, j1 + 1):
                    for i in range(i0, i1 + 1):
                        z = covered_depth(xs, ys, zs, area, ti.cast(i, real), ti.cast(j, real))
                        if z > 0.0:
                            bits = ti.bit_cast(ti.cast(z, ti.f32), ti.u32)
                            key = (ti.cast(bits, ti.u64) << ti.u64(32)) | ti.cast(f, ti.u64)
                            ti.atomic_min(closest[j, i], key)

    @ti.kernel
    def surface_pass(verts: ti.types.ndarray(), faces: ti.types.ndarray(), face_normals: ti.types.ndarray(),
                     face_object: ti.types.ndarray(), materials: ti.types.ndarray(), lights: ti.types.ndarray(),
                     cams: ti.types.ndarray(), view: ti.i32, shading: ti.types.ndarray(),
                     face_id: ti.types.ndarray(), depth: ti.types.ndarray(), bary: ti.types.ndarray(),
                     normal: ti.types.ndarray(), color: ti.types.ndarray(), octaves: ti.template()):
        """shading: (2,) ambient, exposure gain; lights: (L, 4) world direction to the light, intensity."""
        cam = load_camera(cams, view)
        for j, i in face_id:
            f = face_id[j, i]
            if f >= 0:
                ray = vec3((i - cam[14]) / cam[12], (j - cam[15]) / cam[13], 1.0)
                p0 = to_camera_frame(vertex(verts, faces[f, 0]), cam)
                e1 = to_camera_frame(vertex(verts, faces[f, 1]), cam) - p0
                e2 = to_camera_frame(vertex(verts, faces[f, 2]), cam) - p0
                pvec = ray.cross(e2)
                inv_det = 1.0 / e1.dot(pvec)
                u = -p0.dot(pvec) * inv_det
                qvec = (-p0).cross(e1)
                v = ray.dot(qvec) * inv_det
                z = e2.dot(qvec) * inv_det  # the ray has unit z, so its parameter is the z-depth
                depth[j, i] = z
                bary[j, i, 0], bary[j, i, 1], bary[j, i, 2] = 1.0 - u - v, u, v
                n_world = vec3(face_normals[f, 0], face_normals[f, 1], face_normals[f, 2])
                n_cam = vec3(cam[0] * n_world[0] + cam[1] * n_world[1] + cam[2] * n_world[2],
                             cam[3] * n_world[0] + cam[4] * n_world[1] + cam[5] * n_world[2],
                             cam[6] * n_world[0] + cam[7] * n_world[1] + cam[8] * n_world[2])
                if n_cam.dot(ray) > 0.0:
                    n_cam = -n_cam
                    n_world = -n_world
                for k in ti.static(range(3)):
                    normal[j, i, k] = n_cam[k]
                # World position and the direction to the eye, for texture and shading.
                pc = z * ray
                rot = ti.Matrix([[cam[0], cam[1], cam[2]], [cam[3], cam[4], cam[5]], [cam[6], cam[7], cam[8]]])
                tw = vec3(cam[9], cam[10], cam[11])
                pw = rot.transpose() @ (pc - tw)
                to_eye = (rot.transpose() @ (-ray)).normalized()
                obj = face_object[f]
                material = ti.Vector([materials[obj, k] for k in ti.static(range(MATERIAL_WIDTH))])
                albedo = solid_albedo(pw, material, octaves)
                diffuse = shading[0]
                specular = 0.0 * z
                for li in range(lights.shape[0]):
                    to_light = vec3(lights[li, 0], lights[li, 1], lights[li, 2])
                    diffuse += lights[li, 3] * ti.max(0.0, n_world.dot(to_light))
                    half = (to_light + to_eye).normalized()
                    specular += lights[li, 3] * material[5] * ti.pow(ti.max(0.0, n_world.dot(half)), material[6])
                rgb = shading[1] * (albedo * diffuse + specular)
                for k in ti.static(range(3)):
                    color[j, i, k] = rgb[k]

    @ti.kernel
    def albedo_at(points: ti.types.ndarray(), point_object: ti.types.ndarray(), materials: ti.types.ndarray(),
                  albedo: ti.types.ndarray(), octaves: ti.template()):
        for n in range(points.shape[0]):
            obj = point_object[n]
            material = ti.Vector([materials[obj, k] for k in ti.static(range(MATERIAL_WIDTH))])
            a = solid_albedo(vec3(points[n, 0], points[n, 1], points[n, 2]), material, octaves)
            for k in ti.static(range(3)):
                albedo[n, k] = a[k]

    return closest_face_pass, surface_pass, albedo_at


@dataclass
class ViewRender:
    """One rendered view. Empty pixels: face_id -1, depth 0, normal 0, colour = the background.

    color: (H, W, 3) float32 linear RGB (not clipped, no noise); depth: (H, W) z-depth;
    normal: (H, W, 3) camera-frame unit normals facing the camera; face_id: (H, W) int32;
    barycentrics: (H, W, 3) weights of the face's 3 vertices.
    """

    color: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    face_id: np.ndarray
    barycentrics: np.ndarray


@dataclass
class MeshBuffers:
    """A triangle mesh ready for the kernels (arrays in the process's float type).

    vertices: (V, 3) world units; faces: (F, 3) int32; face_normals: (F, 3) unit;
    face_object: (F,) int32 index into materials; materials: (M, 8) rows of texture.Material.row.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_normals: np.ndarray
    face_object: np.ndarray
    materials: np.ndarray

    @staticmethod
    def create(vertices, faces, face_object, materials) -> "MeshBuffers":
        real = arch.settings().np_real
        vertices = np.ascontiguousarray(vertices, dtype=np.float64)
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        tri = vertices[faces]
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(cross, axis=1)
        if np.any(length <= 0):
            raise ValueError(f"mesh has {int(np.sum(length <= 0))} degenerate (zero-area) faces")
        if len(faces) > _FACE_BITS:
            raise ValueError(f"mesh has {len(faces)} faces; the z-buffer key holds 32-bit face ids")
        face_object = np.ascontiguousarray(face_object, dtype=np.int32)
        if face_object.shape != (len(faces),) or face_object.min() < 0 or face_object.max() >= len(materials):
            raise ValueError("face_object must give each face a material index in [0, len(materials))")
        return MeshBuffers(vertices.astype(real), faces, (cross / length[:, None]).astype(real), face_object,
                           np.ascontiguousarray(materials, dtype=real))


def render_view(mesh: MeshBuffers, cameras: np.ndarray, view: int, width: int, height: int,
                lights: np.ndarray, ambient: float, exposure: float, octaves: int,
                background=(0.0, 0.0, 0.0)) -> ViewRender:
    """Rasterize and shade one view.

    cameras: (V, 17) rows of ``camera_row``; view: which row; lights: (L, 4) unit world direction
    towards each light and its intensity; ambient, exposure: scalars of the Lambert model;
    background: the RGB of empty pixels.
    """
    real = arch.settings().np_real
    closest_face_pass, surface_pass, _ = _kernels(arch.settings().real)
    cams = np.ascontiguousarray(cameras, dtype=real)
    closest = np.full((height, width), _UNCLAIMED, dtype=np.uint64)
    closest_face_pass(mesh.vertices, mesh.faces, cams, view, closest)
    face_id = np.where(closest == _UNCLAIMED, NO_FACE, closest & np.uint64(_FACE_BITS)).astype(np.int32)
    depth = np.zeros((height, width), dtype=real)
    bary = np.zeros((height, width, 3), dtype=real)
    normal = np.zeros((height, width, 3), dtype=real)
    color = np.empty((height, width, 3), dtype=real)
    color[:] = background
    shading = np.array([ambient, exposure], dtype=real)
    surface_pass(mesh.vertices, mesh.faces, mesh.face_normals, mesh.face_object, mesh.materials,
                 np.ascontiguousarray(lights, dtype=real), cams, view, shading, face_id, depth, bary, normal,
                 color, octaves)
    return ViewRender(color.astype(np.float32), depth, normal, face_id, bary)


def albedo_at_points(points: np.ndarray, point_object: np.ndarray, materials: np.ndarray, octaves: int) -> np.ndarray:
    """(N, 3) world points with (N,) material indices -> (N, 3) albedo in [0, 1] (the solid texture)."""
    real = arch.settings().np_real
    *_, albedo_kernel = _kernels(arch.settings().real)
    out = np.zeros((len(points), 3), dtype=real)
    if len(points):
        albedo_kernel(np.ascontiguousarray(points, dtype=real), np.ascontiguousarray(point_object, dtype=np.int32),
                      np.ascontiguousarray(materials, dtype=real), out, octaves)
    return out
