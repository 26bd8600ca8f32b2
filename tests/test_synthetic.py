"""The synthetic DTU-format benchmark: rasterizer, texture, ground truth files, priors, TNT scene.

References: brute-force numpy ray casting and numpy twins (tests/synthetic_reference.py), the
camera conventions of dpgs_ti/camera.py, cv2.decomposeProjectionMatrix, pycolmap reading our model.
trimesh's own ray caster needs rtree (not installed, and ~750 rays/s [data §5]), so the ray-mesh
reference is a numpy Moller-Trumbore over every triangle.
"""

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
import scipy.io
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from dpgs_ti.camera import Camera
from dpgs_ti.config import NORMAL_DEGRADE_LEVELS, SyntheticGroundTruthConfig, SyntheticRenderConfig, SyntheticTntConfig
from scenes.synthetic import SCENES, make_scene
from scenes.synthetic.catalogue import SceneGeometry, build_geometry
from scenes.synthetic.degrade import degrade_normals, depth_edges, perturb_normals
from scenes.synthetic.groundtruth import count_views_seeing, sample_surface_grid
from scenes.synthetic.raster import MeshBuffers, albedo_at_points, camera_row, render_view
from scenes.synthetic.rig import dtu_cameras, dtu_intrinsics
from scenes.synthetic.texture import Material
from scenes.synthetic.views import lights_array, render_views
from scenes.synthetic.write_dtu import bounding_sphere, write_dtu_scene
from scenes.synthetic.write_tnt import tnt_name, write_tnt_scene
from tests.synthetic_reference import (perturb_reference, ray_mesh_depth, read_ply_xyz, solid_albedo_reference)

ROOT = Path(__file__).resolve().parents[1]
W, H = 80, 60
RENDER = SyntheticRenderConfig()
COARSE_TRUTH = SyntheticGroundTruthConfig(point_spacing_mm=1.0, init_points=2000)


def primitives_geometry() -> SceneGeometry:
    """A sphere in front of a box on a table: occlusion, silhouettes, planar and curved faces."""
    parts = [trimesh.creation.box([170.0, 170.0, 8.0]), trimesh.creation.icosphere(2, radius=25.0),
             trimesh.creation.box([40.0, 30.0, 50.0])]
    parts[0].apply_translation([0, 0, -4])
    parts[1].apply_translation([-10, -30, 25])
    parts[2].apply_translation([20, 30, 25])
    materials = [Material((0.6, 0.5, 0.4), 0.5, 14.0), Material((0.8, 0.4, 0.3), 0.4, 8.0, 0.3, 30.0),
                 Material((0.3, 0.5, 0.7), 0.4, 9.0)]
    verts, faces, objects, offset = [], [], [], 0
    for k, m in enumerate(parts):
        verts.append(m.vertices)
        faces.append(m.faces + offset)
        objects.append(np.full(len(m.faces), k))
        offset += len(m.vertices)
    return SceneGeometry(np.concatenate(verts), np.concatenate(faces), np.concatenate(objects),
                         np.stack([mat.row(k + 1) for k, mat in enumerate(materials)]), ["a", "b", "c"])


def dtu_view(geometry, index=22, width=W, height=H):
    centre, _ = bounding_sphere(geometry.vertices)
    return dtu_cameras(centre, width, height, np.random.default_rng(0))[index]


def render(geometry, camera, exposure=1.0):
    mesh = MeshBuffers.create(geometry.vertices, geometry.faces, geometry.face_object, geometry.material_rows)
    return render_view(mesh, camera_row(camera)[None], 0, camera.width, camera.height, lights_array(RENDER),
                       RENDER.ambient, exposure, RENDER.texture_octaves, RENDER.background)


@pytest.fixture(scope="module")
def dtu_scene(tmp_path_factory):
    folder = write_dtu_scene("sharp_planar", tmp_path_factory.mktemp("dtu"), W, H, seed=3, truth=COARSE_TRUTH)
    return folder, json.loads((folder / "scene.json").read_text())


# -- rasterizer ----------------------------------------------------------------------------------

def test_depth_and_face_id_match_ray_mesh_intersection():
    geometry = primitives_geometry()
    camera = dtu_view(geometry)
    r = render(geometry, camera)
    jj, ii = np.mgrid[0:H, 0:W]
    pixels = np.stack([ii.ravel(), jj.ravel()], axis=1)
    depth, face, second = ray_mesh_depth(geometry.vertices, geometry.faces, camera, pixels)
    hit = np.isfinite(depth)
    assert 0.2 < hit.mean() < 0.95  # the scene is in view and has a silhouette
    # Pixel centres exactly on an edge may fall either way: only those can differ in coverage.
    got = r.depth.ravel()
    np.testing.assert_array_equal(got > 0, hit)
    np.testing.assert_allclose(got[hit], depth[hit], rtol=1e-10)
    with np.errstate(invalid="ignore"):  # inf - inf where nothing is hit
        unique = hit & (second - depth > 1e-4 * depth)  # ties below float32 z resolution go to the lower id
    np.testing.assert_array_equal(r.face_id.ravel()[unique], face[unique])
    assert np.all(r.face_id.ravel()[~hit] == -1)


def test_catalogue_scene_depth_matches_ray_mesh_on_sampled_pixels():
    geometry = build_geometry("thin_parts")
    camera = dtu_view(geometry, index=24, width=160, height=120)
    r = render(geometry, camera)
    rng = np.random.default_rng(1)
    pixels = np.stack([rng.integers(0, 160, 150), rng.integers(0, 120, 150)], axis=1)
    depth, _, _ = ray_mesh_depth(geometry.vertices, geometry.faces, camera, pixels)
    got = r.depth[pixels[:, 1], pixels[:, 0]]
    hit = np.isfinite(depth)
    np.testing.assert_array_equal(got > 0, hit)
    np.testing.assert_allclose(got[hit], depth[hit], rtol=1e-10)


def test_barycentrics_reconstruct_the_pixel_ray_point():
    geometry = primitives_geometry()
    camera = dtu_view(geometry)
    r = render(geometry, camera)
    valid = r.face_id >= 0
    tri = geometry.vertices[geometry.faces[r.face_id[valid]]]
    from_bary = np.einsum("nk,nkc->nc", r.barycentrics[valid], tri)
    from_depth = camera.backproject(r.depth)[valid]
    np.testing.assert_allclose(from_bary, from_depth, atol=1e-9)
    assert r.barycentrics[valid].min() > -1e-5 and np.allclose(r.barycentrics[valid].sum(axis=1), 1.0)


def test_normal_gt_faces_camera_and_is_the_face_normal():
    geometry = primitives_geometry()
    camera = dtu_view(geometry)
    r = render(geometry, camera)
    valid = r.face_id >= 0
    n = r.normal[valid]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    points = (camera.pixel_rays() * r.depth[..., None])[valid]
    assert np.all(np.sum(n * points, axis=1) <= 0)
    face_normals = trimesh.Trimesh(geometry.vertices, geometry.faces, process=False).face_normals
    expected = face_normals[r.face_id[valid]] @ camera.R.T
    np.testing.assert_allclose(np.abs(np.sum(n * expected, axis=1)), 1.0, atol=1e-12)
    assert np.all(r.normal[~valid] == 0)


def test_texture_kernel_matches_numpy_twin():
    rng = np.random.default_rng(2)
    points = rng.uniform(-80, 80, size=(500, 3))
    rows = np.stack([Material((0.7, 0.5, 0.3), 0.5, 8.0).row(3), Material((0.2, 0.6, 0.4), 0.05, 20.0).row(9)])
    owner = rng.integers(0, 2, len(points))
    got = albedo_at_points(points, owner, rows, RENDER.texture_octaves)
    want = np.empty_like(got)
    for k in range(2):
        want[owner == k] = solid_albedo_reference(points[owner == k], rows[k], RENDER.texture_octaves)
    np.testing.assert_allclose(got, want, atol=1e-9)
    assert got[owner == 0].std(axis=0).min() > 0.03  # textured
    assert got[owner == 1].std(axis=0).max() < 0.03  # low texture


def test_shading_matches_lambert_blinn_phong_reference():
    geometry = primitives_geometry()
    camera = dtu_view(geometry)
    r = render(geometry, camera, exposure=1.1)
    valid = r.face_id >= 0
    points = camera.backproject(r.depth)[valid]
    obj = geometry.face_object[r.face_id[valid]]
    albedo = np.empty_like(points)
    for k in range(len(geometry.material_rows)):
        albedo[obj == k] = solid_albedo_reference(points[obj == k], geometry.material_rows[k], RENDER.texture_octaves)
    n_world = r.normal[valid] @ camera.R
    to_eye = camera.center - points
    to_eye /= np.linalg.norm(to_eye, axis=1, keepdims=True)
    diffuse, specular = np.full(len(points), RENDER.ambient), np.zeros(len(points))
    for light in lights_array(RENDER):
        l, intensity = light[:3], light[3]
        diffuse += intensity * np.maximum(0, n_world @ l)
        half = (l + to_eye) / np.linalg.norm(l + to_eye, axis=1, keepdims=True)
        rows = geometry.material_rows[obj]
        specular += intensity * rows[:, 5] * np.maximum(0, np.sum(n_world * half, axis=1)) ** rows[:, 6]
    want = 1.1 * (albedo * diffuse[:, None] + specular[:, None])
    np.testing.assert_allclose(r.color[valid], want, atol=2e-6)  # colour is stored as float32


def test_supersampled_colour_is_the_box_average_aligned_with_the_pixel_grid():
    geometry = primitives_geometry()
    camera = dtu_view(geometry, width=120, height=90)
    config = replace(RENDER, supersample=2, image_noise_sigma=0.0, exposure_range=(1.0, 1.0))
    image = render_views(geometry, [camera], np.random.default_rng(0), config).images[0] / 255.0
    fine = render(geometry, camera.scaled(0.5)).color.reshape(90, 2, 120, 2, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(image, np.clip(fine, 0, 1), atol=0.5 / 255 + 1e-6)
    # Away from depth edges the anti-aliased image is the single-sample one (same pixel centres).
    single = render(geometry, camera)
    inner = ~ndimage.binary_dilation(depth_edges(single.depth), iterations=2)
    difference = np.abs(image - np.clip(single.color, 0, 1))
    assert difference[inner].mean() < 0.01 and difference[~inner].mean() > 2 * difference[inner].mean()


# -- ground truth --------------------------------------------------------------------------------

def test_surface_lattice_density_and_points_on_faces():
    box = trimesh.creation.box([20.0, 10.0, 5.0])
    points, owner = sample_surface_grid(box.vertices, box.faces, 0.25)
    assert abs(len(points) * 0.25 ** 2 / box.area - 1.0) < 0.15
    tri = box.vertices[box.faces[owner]]
    bary = trimesh.triangles.points_to_barycentric(tri, points)
    assert bary.min() > -1e-9
    # every point of a dense surface sampling has a neighbour within ~ the spacing
    gaps = cKDTree(points).query(points, k=2)[0][:, 1]
    assert np.percentile(gaps, 99) < 0.4


def test_views_seeing_separates_front_and_back_points():
    geometry = primitives_geometry()
    camera = dtu_view(geometry)
    r = render(geometry, camera)
    centre = np.array([-10.0, -30.0, 25.0])  # the sphere
    towards = camera.center - centre
    towards /= np.linalg.norm(towards)
    front, back = centre + 24.9 * towards, centre - 24.9 * towards
    seen = count_views_seeing(np.stack([front, back]), camera_row(camera)[None], r.depth[None], 3.0)
    np.testing.assert_array_equal(seen, [1, 0])


def test_world_mat_decomposes_into_the_rig_cameras(dtu_scene):
    folder, info = dtu_scene
    cams = np.load(folder / "cameras.npz")
    geometry = build_geometry("sharp_planar", seed=3)
    centre, radius = bounding_sphere(geometry.vertices)
    rig = dtu_cameras(centre, W, H, np.random.default_rng(3))
    assert len([k for k in cams.files if k.startswith("world_mat_") and "inv" not in k]) == 49
    fx, fy, cx, cy = dtu_intrinsics(W, H)
    for index in (0, 22, 25, 28, 48):
        K, R, c_h = cv2.decomposeProjectionMatrix(cams[f"world_mat_{index}"][:3])[:3]
        K = K / K[2, 2]
        np.testing.assert_allclose(K, [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], atol=1e-9)
        np.testing.assert_allclose(R, rig[index].R, atol=1e-9)
        np.testing.assert_allclose(c_h[:3, 0] / c_h[3, 0], rig[index].center, atol=1e-7)
        np.testing.assert_allclose(-R @ (c_h[:3, 0] / c_h[3, 0]), rig[index].t, atol=1e-7)
        scale_mat = cams[f"scale_mat_{index}"]
        np.testing.assert_allclose(scale_mat, [[radius, 0, 0, centre[0]], [0, radius, 0, centre[1]],
                                               [0, 0, radius, centre[2]], [0, 0, 0, 1]])
    assert 100.0 <= radius <= 150.0
    assert info["scan"] == 203 and info["units"] == "mm"
    assert info["view_sets"] == {"small_overlap": [22, 25, 28], "large_overlap": [23, 24, 33]}


def test_files_depth_normals_and_masks_are_consistent(dtu_scene):
    folder, info = dtu_scene
    for key, rel in info["files"].items():
        assert (folder / rel).exists(), key
    depth = np.load(folder / "depth" / "000022.npy")
    normal = np.load(folder / "normal_gt" / "000022.npy")
    image = cv2.imread(str(folder / "image" / "000022.png"))
    mask = cv2.imread(str(folder / "mask" / "022.png"))
    assert depth.shape == (H, W) and depth.dtype == np.float32 and normal.shape == (H, W, 3)
    assert image.shape == (H, W, 3) and mask.shape == (H, W, 3)
    # The object mask lies inside the depth support; the table is in depth but not in the mask.
    assert np.all(depth[mask[..., 0] > 0] > 0) and (depth > 0).sum() > (mask[..., 0] > 0).sum() > 0
    valid = depth > 0
    np.testing.assert_allclose(np.linalg.norm(normal[valid], axis=1), 1.0, atol=1e-5)
    assert np.all(normal[~valid] == 0)
    # Depth matches a fresh ray cast through a few pixels.
    cams = np.load(folder / "cameras.npz")
    K, R, c_h = cv2.decomposeProjectionMatrix(cams["world_mat_22"][:3])[:3]
    K = K / K[2, 2]
    camera = Camera.from_K_Rt(K, R, -R @ (c_h[:3, 0] / c_h[3, 0]), W, H)
    geometry = build_geometry("sharp_planar", seed=3)
    pixels = np.argwhere(valid)[::37][:, ::-1]
    ref, _, _ = ray_mesh_depth(geometry.vertices, geometry.faces, camera, pixels)
    np.testing.assert_allclose(depth[pixels[:, 1], pixels[:, 0]], ref, rtol=1e-6)


def test_obsmask_covers_the_seen_surface_and_little_else(dtu_scene):
    folder, info = dtu_scene
    stl, _ = read_ply_xyz(folder / "Points" / "stl" / "stl203_total.ply")
    mat = scipy.io.loadmat(folder / "ObsMask" / "ObsMask203_10.mat")
    obs, bb, res = mat["ObsMask"].astype(bool), mat["BB"], mat["Res"]
    assert obs.ndim == 3 and bb.shape == (2, 3) and res.shape == (1, 1) and res[0, 0] == 2.0
    # The evaluator's indexing [eval §1.1]: every seen GT point lands in an observed voxel.
    grid = np.round((stl - bb[0]) / res[0, 0]).astype(int)
    assert np.all(grid >= 0) and np.all(grid < obs.shape)
    assert obs[grid[:, 0], grid[:, 1], grid[:, 2]].all()
    # ...and observed voxels stay within the band of the seen surface: the margin, the visibility
    # slack (3 pixel footprints at the farthest depth), the one-voxel dilation and the lattice step.
    centres = bb[0] + np.argwhere(obs) * res[0, 0]
    far = cKDTree(stl).query(centres)[0]
    fx = dtu_intrinsics(W, H)[0]
    slack = COARSE_TRUTH.visibility_tolerance_px * 700.0 / fx
    band = info["ground_truth"]["obsmask_margin_mm"] + slack + 2 * np.sqrt(3) * res[0, 0] + COARSE_TRUTH.point_spacing_mm
    assert far.max() <= band
    assert obs.mean() < 0.6
    # Hidden surfaces are not in the stl: the table under the box and the stairs is never seen.
    geometry = build_geometry("sharp_planar", 3)
    all_points = sample_surface_grid(geometry.vertices, geometry.faces, COARSE_TRUTH.point_spacing_mm)[0]
    assert len(stl) < 0.9 * len(all_points)
    plane = scipy.io.loadmat(folder / "ObsMask" / "Plane203.mat")["P"].reshape(4)
    above = np.c_[stl, np.ones(len(stl))] @ plane > 0
    assert np.all(stl[above, 2] > 0.99) and np.all(stl[~above, 2] < 1.01) and 0.1 < above.mean() < 0.9


def test_points_gt_is_noisy_near_the_surface(dtu_scene):
    folder, info = dtu_scene
    stl, _ = read_ply_xyz(folder / "Points" / "stl" / "stl203_total.ply")
    pts, data = read_ply_xyz(folder / "points_gt.ply")
    assert len(pts) == info["points_gt"]["count"] and "red" in data.dtype.names
    d = cKDTree(stl).query(pts)[0]
    noise = info["points_gt"]["noise_mm"]
    # 3-D Gaussian noise of sigma per axis: median distance ~1.54 sigma (minus the 1 mm lattice effect)
    assert 0.8 * noise < np.median(d) < 2.0 * noise
    assert np.mean(d > 10 * noise) == pytest.approx(info["points_gt"]["outlier_fraction"], abs=0.01)


def test_mesh_gt_is_the_seen_part_of_the_scene_mesh(dtu_scene):
    folder, info = dtu_scene
    mesh = trimesh.load(folder / "mesh_gt.ply", process=False)
    assert len(mesh.faces) == info["ground_truth"]["mesh_faces"] < info["ground_truth"]["mesh_faces_total"]
    stl, _ = read_ply_xyz(folder / "Points" / "stl" / "stl203_total.ply")
    probe = stl[::max(1, len(stl) // 60)]
    tri = np.repeat(mesh.triangles[None], len(probe), axis=0).reshape(-1, 3, 3)
    closest = trimesh.triangles.closest_point(tri, np.repeat(probe, len(mesh.faces), axis=0))
    d = np.linalg.norm(closest - np.repeat(probe, len(mesh.faces), axis=0), axis=1).reshape(len(probe), -1).min(axis=1)
    assert d.max() < 1e-3  # every seen GT point lies on a kept face


# -- normal priors -------------------------------------------------------------------------------

def test_perturb_kernel_matches_numpy_twin():
    rng = np.random.default_rng(4)
    normals = rng.normal(size=(12, 9, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    rotvec, noise = rng.normal(scale=0.5, size=(12, 9, 3)), rng.normal(scale=0.1, size=(12, 9, 3))
    rays = np.concatenate([rng.normal(scale=0.3, size=(12, 9, 2)), np.ones((12, 9, 1))], axis=-1)
    got = perturb_normals(normals, rotvec, noise, rays)
    np.testing.assert_allclose(got, perturb_reference(normals, rotvec, noise, rays), atol=1e-6)


def test_degraded_priors_are_unit_facing_and_worse_with_level():
    geometry = primitives_geometry()
    camera = dtu_view(geometry, width=160, height=120)
    r = render(geometry, camera)
    rays = camera.pixel_rays()
    valid = r.depth > 0
    errors = []
    for name in ("fine", "medium", "coarse"):
        prior = degrade_normals(r.normal, r.depth, rays, NORMAL_DEGRADE_LEVELS[name], np.random.default_rng(5))
        assert prior.dtype == np.float32 and np.isfinite(prior).all()
        np.testing.assert_allclose(np.linalg.norm(prior, axis=-1), 1.0, atol=1e-5)
        assert np.all(np.sum(prior * rays, axis=-1) <= 1e-6)
        cos = np.clip(np.sum(prior[valid] * r.normal[valid], axis=-1), -1, 1)
        errors.append(np.degrees(np.arccos(cos)).mean())
    assert 1.0 < errors[0] < errors[1] < errors[2] < 40.0
    # The default level stays close to the truth: most pixels within 11.25 degrees.
    assert errors[0] < 8.0


# -- catalogue, rig, command line ----------------------------------------------------------------

def test_catalogue_scenes_fit_the_dtu_bounding_sphere():
    dtu = [name for name in SCENES if name != "statue_360"]
    assert len(dtu) >= 8
    for name in dtu:
        geometry = build_geometry(name)
        _, radius = bounding_sphere(geometry.vertices)
        assert 100.0 <= radius <= 150.0, name
        assert geometry.vertices[:, 2].min() == pytest.approx(-8.0)  # the table top is at z = 0


def test_view_numbering_gives_small_and_large_overlap_sets():
    cameras = dtu_cameras(np.zeros(3), W, H, np.random.default_rng(0))

    def spread(indices):
        axes = np.stack([cameras[i].R[2] for i in indices])
        return np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1))).max()

    assert spread([22, 25, 28]) > 25.0 and spread([23, 24, 33]) < 15.0
    distances = [np.linalg.norm(c.center) for c in cameras]
    assert 450 < min(distances) and max(distances) < 700


def test_make_scene_tool_lists_the_catalogue():
    out = subprocess.run([sys.executable, str(ROOT / "tools" / "make_scene.py"), "--list"], capture_output=True,
                         text=True, check=True, cwd=ROOT).stdout.splitlines()
    assert [line.split()[0] for line in out] == list(SCENES)
    with pytest.raises(ValueError, match="unknown synthetic scene 'nope'"):
        make_scene("nope", "/nonexistent")


# -- the 360-degree TNT-style scene -------------------------------------------------------------

def test_tnt_scene_colmap_model_and_ground_truth(tmp_path):
    rig = replace(SyntheticTntConfig(), point_spacing_m=0.03, colmap_points=200,
                  rings=((0.9, 2.4, 8), (1.8, 2.2, 6)))
    folder = write_tnt_scene("statue_360", tmp_path, 64, 48, seed=1, rig=rig)
    stem = tnt_name("statue_360")
    rec = pycolmap.Reconstruction(str(folder / "sparse" / "0"))
    assert rec.num_images() == 14 and rec.num_points3D() > 100
    camera = rec.cameras[1]
    fx, fy, cx, cy = camera.params
    gt_from_colmap = np.loadtxt(folder / f"{stem}_trans.txt")
    lines = (folder / f"{stem}_COLMAP_SfM.log").read_text().split("\n")
    gt_points, _ = read_ply_xyz(folder / f"{stem}.ply")
    crop = json.loads((folder / f"{stem}.json").read_text())
    assert crop["class_name"] == "SelectionPolygonVolume" and crop["orthogonal_axis"] == "Z"
    # Rebuild our cameras in the GT frame and check COLMAP's pose, intrinsics (+0.5) and log agree.
    from scenes.synthetic.rig import ring_cameras

    ours = ring_cameras(64, 48, np.random.default_rng(1), rig)
    scale = np.cbrt(np.linalg.det(gt_from_colmap[:3, :3]))
    assert scale == pytest.approx(1.0 / rig.colmap_scale)
    np.testing.assert_allclose([fx, fy, cx, cy], [ours[0].fx, ours[0].fy, ours[0].cx + 0.5, ours[0].cy + 0.5])
    probe = gt_points[::997][:50]
    for k, image in sorted(rec.images.items()):
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        R, t = pose.rotation.matrix(), pose.translation
        assert lines[5 * (k - 1)].split() == [str(k - 1), str(k - 1), "0"]
        c2w = np.array([[float(v) for v in lines[5 * (k - 1) + 1 + r].split()] for r in range(4)])
        np.testing.assert_allclose(c2w[:3, :3], R.T, atol=1e-9)
        np.testing.assert_allclose(c2w[:3, 3], -R.T @ t, atol=1e-9)
        probe_colmap = (probe - gt_from_colmap[:3, 3]) @ np.linalg.inv(gt_from_colmap[:3, :3]).T
        xc = probe_colmap @ R.T + t
        uv_colmap = np.c_[fx * xc[:, 0] / xc[:, 2] + cx, fy * xc[:, 1] / xc[:, 2] + cy]
        uv_ours, z = ours[k - 1].project(probe)
        np.testing.assert_allclose(uv_colmap - 0.5, uv_ours, atol=1e-7)
        np.testing.assert_allclose(xc[:, 2] * scale, z, rtol=1e-9)
    # points3D reproject onto their track keypoints.
    for point_id, point in list(rec.points3D.items())[:30]:
        for element in point.track.elements:
            image = rec.images[element.image_id]
            pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
            xc = pose.rotation.matrix() @ point.xyz + pose.translation
            uv = np.array([fx * xc[0] / xc[2] + cx, fy * xc[1] / xc[2] + cy])
            np.testing.assert_allclose(uv, image.points2D[element.point2D_idx].xy, atol=1e-6)
    # depth/ is in COLMAP units: back-projected with image 1's COLMAP pose and mapped by _trans.txt,
    # it lands on the GT points (metres).
    depth = np.load(folder / "depth" / "000001.npy")
    assert depth.shape == (48, 64) and (depth > 0).mean() > 0.1
    pose = rec.images[1].cam_from_world() if callable(rec.images[1].cam_from_world) else rec.images[1].cam_from_world
    colmap_camera = Camera(fx, fy, cx - 0.5, cy - 0.5, 64, 48, pose.rotation.matrix(), pose.translation)
    on_surface = colmap_camera.backproject(depth)[depth > 0]
    in_gt = on_surface @ gt_from_colmap[:3, :3].T + gt_from_colmap[:3, 3]
    assert np.percentile(cKDTree(gt_points).query(in_gt)[0], 95) < rig.point_spacing_m
    assert (folder / "images" / "000001.jpg").exists() and (folder / "normal" / "000001.npy").exists()
