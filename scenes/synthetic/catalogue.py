"""The built-in synthetic scenes: procedural triangle meshes with materials, in world units.

DTU-style scenes are in millimetres with the table top at z = 0 (z up) and the object within a
bounding sphere of radius 100-150 mm; the 360-degree TNT-style scene is in metres.

No installed package ships a real 3-D mesh (trimesh and scikit-image carry no model files;
pyvista is not installed), so the scenes are built from ``trimesh.creation`` primitives without
booleans. The ``horse`` scene is the closest substitute: a real shape shipped by scikit-image
(the horse silhouette, ``skimage.data.horse()``), extruded and rounded by marching cubes.
"""

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import trimesh
from scipy import ndimage

from scenes.synthetic.texture import Material

TABLE_SIZE_MM = 170.0  # a square table top (a box: no long sliver triangles after subdivision)
TABLE_THICKNESS_MM = 8.0
MAX_EDGE_MM = 4.0  # subdivide so that no triangle edge is longer (short raster loops, flat-normal error)
MAX_EDGE_M = 0.03

MATERIALS = {
    "table": Material((0.62, 0.48, 0.34), 0.55, 14.0),
    "table_plain": Material((0.70, 0.68, 0.64), 0.04, 20.0),
    "stone": Material((0.72, 0.70, 0.62), 0.60, 10.0, 0.05, 16.0),
    "ceramic": Material((0.80, 0.45, 0.30), 0.45, 8.0, 0.35, 40.0),
    "plastic": Material((0.30, 0.55, 0.75), 0.40, 9.0, 0.25, 24.0),
    "metal": Material((0.60, 0.62, 0.66), 0.35, 6.0, 0.50, 60.0),
    "paper": Material((0.86, 0.85, 0.82), 0.03, 20.0),
    "wood": Material((0.66, 0.50, 0.30), 0.50, 7.0, 0.05, 12.0),
    "moss": Material((0.40, 0.60, 0.35), 0.55, 8.0),
    "bronze_mm": Material((0.55, 0.40, 0.25), 0.50, 6.0, 0.35, 40.0),
    # Metre-scale materials of the 360-degree scene (feature sizes in metres).
    "ground_m": Material((0.55, 0.52, 0.46), 0.55, 0.12),
    "stone_m": Material((0.70, 0.66, 0.58), 0.60, 0.08, 0.05, 16.0),
    "bronze_m": Material((0.55, 0.40, 0.25), 0.45, 0.06, 0.40, 40.0),
}


@dataclass
class Part:
    mesh: trimesh.Trimesh
    material: str


@dataclass
class SceneSpec:
    """A catalogue entry. kind "dtu" (mm, 49-view cap) or "tnt" (m, 360-degree rings)."""

    description: str
    build: Callable[[np.random.Generator], list]
    kind: str = "dtu"
    stresses: list = field(default_factory=list)


# -- mesh helpers --------------------------------------------------------------------------------

def _moved(mesh: trimesh.Trimesh, translation=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """Rotate about x, y, z (degrees, in that order) around the origin, then translate."""
    m = mesh.copy()
    for axis, angle in zip(np.eye(3), rotation_deg):
        if angle:
            m.apply_transform(trimesh.transformations.rotation_matrix(np.radians(angle), axis))
    m.apply_translation(translation)
    return m


def _on_table(mesh: trimesh.Trimesh, x: float, y: float, sink: float = 0.5) -> trimesh.Trimesh:
    """Place a mesh so that its lowest point is ``sink`` below the table top at (x, y)."""
    m = mesh.copy()
    lo = m.bounds[0]
    m.apply_translation([x, y, -lo[2] - sink])
    return m


def _table(material: str = "table") -> Part:
    top = trimesh.creation.box([TABLE_SIZE_MM, TABLE_SIZE_MM, TABLE_THICKNESS_MM])
    return Part(_moved(top, (0, 0, -TABLE_THICKNESS_MM / 2)), material)


def _lumpy_sphere(rng, radius, amplitude, subdivisions=4, stretch=(1.0, 1.0, 1.0)) -> trimesh.Trimesh:
    """An icosphere with a smooth random radial displacement (a few low-order bumps)."""
    m = trimesh.creation.icosphere(subdivisions, radius=1.0)
    d = m.vertices.copy()
    bump = np.zeros(len(d))
    for _ in range(6):
        centre = rng.normal(size=3)
        centre /= np.linalg.norm(centre)
        bump += rng.uniform(-1, 1) * np.exp(-np.sum((d - centre) ** 2, axis=1) / rng.uniform(0.2, 0.6))
    m.vertices = d * (radius * (1.0 + amplitude * bump))[:, None] * np.asarray(stretch)
    return m


def _shell_of_revolution(profile_rz, sections=96) -> trimesh.Trimesh:
    """Revolve a closed (r, z) polygon around the z axis (a watertight solid of revolution)."""
    profile = np.asarray(profile_rz, dtype=np.float64)
    return trimesh.creation.revolve(np.vstack([profile, profile[:1]]), sections=sections)


# -- the scenes ------------------------------------------------------------------------------------

def _textured_object(rng):
    stone = _lumpy_sphere(rng, 42.0, 0.18, stretch=(1.1, 0.9, 0.85))
    return [_table(), Part(_on_table(stone, 0.0, 0.0, sink=2.0), "stone")]


def _smooth_curves(rng):
    sphere = trimesh.creation.icosphere(4, radius=28.0)
    torus = trimesh.creation.torus(28.0, 10.0, major_sections=72, minor_sections=32)
    capsule = trimesh.creation.capsule(height=50.0, radius=14.0, count=[48, 24])
    return [_table(),
            Part(_on_table(sphere, -40.0, 25.0), "ceramic"),
            Part(_on_table(torus, 35.0, 20.0), "plastic"),
            Part(_on_table(_moved(capsule, rotation_deg=(0, 90, 25)), -5.0, -45.0), "metal")]


def _sharp_planar(rng):
    parts = [_table()]
    for k in range(4):  # stairs: adjacent boxes of growing height, no overlap
        h = 14.0 * (k + 1)
        step = trimesh.creation.box([54.0, 16.0, h])
        parts.append(Part(_moved(step, (-25.0, -40.0 + 16.0 * k + 8.0, h / 2 - 0.5)), "wood"))
    box = trimesh.creation.box([38.0, 30.0, 34.0])
    parts.append(Part(_on_table(_moved(box, rotation_deg=(0, 0, 30)), 50.0, -20.0), "plastic"))
    pyramid = trimesh.creation.cone(radius=26.0, height=40.0, sections=4)
    parts.append(Part(_on_table(_moved(pyramid, rotation_deg=(0, 0, 20)), 45.0, 45.0), "stone"))
    return parts


def _low_texture(rng):
    box = trimesh.creation.box([90.0, 60.0, 55.0])
    cylinder = trimesh.creation.cylinder(22.0, 70.0, sections=96)
    return [_table("table_plain"),
            Part(_on_table(_moved(box, rotation_deg=(0, 0, 15)), -15.0, 5.0), "paper"),
            Part(_on_table(cylinder, 55.0, -45.0), "paper")]


def _thin_parts(rng):
    parts = [_table()]
    for k, (x, y) in enumerate([(-55, -30), (-30, -50), (-5, -35), (20, -55)]):
        rod = trimesh.creation.cylinder(1.5 + 0.5 * k, 75.0, sections=24)
        parts.append(Part(_on_table(rod, x, y), "metal"))
    plate = trimesh.creation.box([70.0, 2.0, 45.0])
    parts.append(Part(_on_table(_moved(plate, rotation_deg=(0, 0, -20)), -10.0, 25.0), "wood"))
    ring = trimesh.creation.torus(26.0, 2.5, major_sections=96, minor_sections=16)
    parts.append(Part(_on_table(_moved(ring, rotation_deg=(90, 0, 30)), 50.0, 20.0), "ceramic"))
    return parts


def _concave(rng):
    bowl = _shell_of_revolution([(0.0, 0.0), (30.0, 0.0), (44.0, 14.0), (50.0, 34.0), (46.0, 34.0),
                                 (40.0, 17.0), (28.0, 5.0), (0.0, 5.0)])
    cup = _shell_of_revolution([(0.0, 0.0), (20.0, 0.0), (22.0, 60.0), (19.0, 60.0), (17.0, 4.0), (0.0, 4.0)])
    parts = [_table(), Part(_on_table(bowl, -30.0, 10.0), "ceramic"), Part(_on_table(cup, 50.0, 35.0), "plastic")]
    # A U-channel of three boxes opening towards the cameras (self-occlusion inside).
    for size, centre in [((50.0, 4.0, 30.0), (30.0, -20.0, 14.5)), ((4.0, 30.0, 30.0), (7.0, -37.0, 14.5)),
                         ((4.0, 30.0, 30.0), (53.0, -37.0, 14.5))]:
        parts.append(Part(_moved(trimesh.creation.box(size), centre), "wood"))
    return parts


def _multi_object(rng):
    parts = [_table()]
    placements = [("cylinder", -50.0, -55.0, "metal"), ("sphere", -10.0, -10.0, "ceramic"),
                  ("box", 45.0, 40.0, "plastic"), ("cylinder", 30.0, -45.0, "wood"),
                  ("cone", -50.0, 40.0, "stone"), ("sphere", 55.0, -5.0, "moss")]
    for kind, x, y, material in placements:
        if kind == "cylinder":
            mesh = trimesh.creation.cylinder(9.0, rng.uniform(70.0, 85.0), sections=48)
        elif kind == "sphere":
            mesh = trimesh.creation.icosphere(3, radius=rng.uniform(18.0, 24.0))
        elif kind == "box":
            mesh = _moved(trimesh.creation.box([30.0, 30.0, 45.0]), rotation_deg=(0, 0, rng.uniform(0, 90)))
        else:
            mesh = trimesh.creation.cone(radius=20.0, height=50.0, sections=64)
        parts.append(Part(_on_table(mesh, x, y), material))
    return parts


def _horse(rng):
    """scikit-image's horse silhouette (a real shape), 110 mm long, 18 mm thick, edges rounded."""
    from skimage import data, measure

    silhouette = ~data.horse()  # True on the horse, (328, 400)
    voxel = 0.8  # mm
    scale = 110.0 / silhouette.shape[1]
    step = max(1, int(round(voxel / scale)))
    mask2d = silhouette[::step, ::step]
    px = scale * step
    thickness = 18.0
    nz = int(np.ceil(thickness / px)) + 6
    inside = np.zeros((mask2d.shape[0] + 6, mask2d.shape[1] + 6, nz), dtype=bool)
    inside[3:-3, 3:-3, 3:-3] = mask2d[:, :, None]
    # Round the slab: signed distance, then the iso-surface 2 px inside the box-like solid.
    sdf = ndimage.distance_transform_edt(~inside) - ndimage.distance_transform_edt(inside)
    sdf = ndimage.gaussian_filter(sdf, 1.0)
    verts, faces, _, _ = measure.marching_cubes(sdf, level=1.5)
    rows, cols, depth = verts[:, 0], verts[:, 1], verts[:, 2]
    # image rows go down: z = -row; image columns -> x; slab axis -> y
    world = np.stack([cols * px, (depth - nz / 2) * px, -rows * px], axis=1)
    mesh = trimesh.Trimesh(world, faces[:, ::-1], process=True)
    mesh.apply_translation([-mesh.bounds.mean(axis=0)[0], -mesh.bounds.mean(axis=0)[1], 0.0])
    return [_table(), Part(_on_table(_moved(mesh, rotation_deg=(0, 0, 10)), 0.0, 0.0, sink=1.0), "bronze_mm")]


def _statue_360(rng):
    """A metre-scale statue on a plinth, for cameras all around (units: metres)."""
    ground = _moved(trimesh.creation.box([2.6, 2.6, 0.05]), (0, 0, -0.025))
    plinth = _moved(trimesh.creation.box([0.6, 0.5, 0.4]), (0, 0, 0.2 - 0.005), (0, 0, 15))
    body = _moved(_lumpy_sphere(rng, 0.26, 0.2, subdivisions=4, stretch=(0.9, 0.8, 1.4)), (0, 0, 0.72))
    head = _moved(trimesh.creation.icosphere(3, radius=0.12), (0.02, 0.0, 1.2))
    arm = trimesh.creation.capsule(height=0.45, radius=0.05, count=[24, 12])
    return [Part(ground, "ground_m"), Part(plinth, "stone_m"), Part(body, "bronze_m"), Part(head, "bronze_m"),
            Part(_moved(arm, (0.27, 0.0, 0.8), (0, 35, 0)), "bronze_m"),
            Part(_moved(arm, (-0.27, 0.05, 0.85), (0, -50, 10)), "bronze_m")]


SCENES = {
    "textured_object": SceneSpec("a textured lumpy stone on a textured table", _textured_object,
                                 stresses=["texture", "smooth free-form"]),
    "smooth_curves": SceneSpec("sphere, torus and lying capsule (smooth curved, specular)", _smooth_curves,
                               stresses=["curvature", "specular"]),
    "sharp_planar": SceneSpec("stairs, a rotated box and a pyramid (sharp planar structure)", _sharp_planar,
                              stresses=["planes", "sharp edges"]),
    "low_texture": SceneSpec("a large box and a cylinder of nearly flat albedo on a plain table", _low_texture,
                             stresses=["low texture"]),
    "thin_parts": SceneSpec("thin rods (1.5-3 mm radius), a 2 mm plate and a thin upright ring", _thin_parts,
                            stresses=["thin structures"]),
    "concave": SceneSpec("a bowl, a cup and a U-channel (concavities, self-occlusion)", _concave,
                         stresses=["concavity", "self-occlusion"]),
    "multi_object": SceneSpec("six objects spread over the table (depth discontinuities)", _multi_object,
                              stresses=["depth discontinuities", "occlusion"]),
    "horse": SceneSpec("scikit-image's horse silhouette extruded and rounded (a real shape, thin legs)", _horse,
                       stresses=["real shape", "thin parts"]),
    "statue_360": SceneSpec("metre-scale statue on a plinth, 60 cameras all around, COLMAP + TNT files",
                            _statue_360, kind="tnt", stresses=["360-degree", "TNT protocol"]),
}


@dataclass
class SceneGeometry:
    """All parts of a scene as one mesh. vertices (V, 3) float64 world units, faces (F, 3) int32,
    face_object (F,) int32 index into materials (0 = table or ground: not in the object mask),
    material_rows (M, 8) texture rows, material_names (M,)."""

    vertices: np.ndarray
    faces: np.ndarray
    face_object: np.ndarray
    material_rows: np.ndarray
    material_names: list


def build_geometry(name: str, seed: int = 0) -> SceneGeometry:
    """Build the named scene's mesh, subdivided to a maximum edge (MAX_EDGE_MM or MAX_EDGE_M)."""
    if name not in SCENES:
        raise ValueError(f"unknown synthetic scene {name!r} (known: {', '.join(SCENES)})")
    spec = SCENES[name]
    parts = spec.build(np.random.default_rng(seed))
    max_edge = MAX_EDGE_M if spec.kind == "tnt" else MAX_EDGE_MM
    verts, faces, objects, rows, names = [], [], [], [], []
    offset = 0
    for index, part in enumerate(parts):
        v, f = trimesh.remesh.subdivide_to_size(part.mesh.vertices, part.mesh.faces, max_edge, max_iter=20)
        area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        f = f[area > 1e-12 * max_edge ** 2]
        verts.append(v)
        faces.append(f + offset)
        objects.append(np.full(len(f), index, dtype=np.int32))
        offset += len(v)
        rows.append(MATERIALS[part.material].row(seed=index + 1))
        names.append(part.material)
    return SceneGeometry(np.concatenate(verts), np.concatenate(faces).astype(np.int32),
                         np.concatenate(objects), np.stack(rows), names)
