"""TSDF fusion and mesh extraction against a numpy twin of Open3D's rule and an analytic sphere."""

import numpy as np
import pytest
from skimage.measure import marching_cubes

from dpgs_ti.camera import Camera
from dpgs_ti.config import TSDFConfig, tsdf_preset
from dpgs_ti.mesh import filter_components, fuse_tsdf, mesh_from_tsdf, mesh_to_world, triangle_cells

RADIUS = 0.5
CFG = TSDFConfig(voxel_size=0.02, sdf_trunc=0.08, keep_components=0, min_component_faces=1)


def sphere_depth(cam: Camera, centre, radius) -> np.ndarray:
    """Exact z-depth of a sphere (0 where the ray misses)."""
    rays = cam.pixel_rays()
    o = cam.to_camera(np.asarray(centre, dtype=np.float64)[None])[0]
    a, b, c = (rays**2).sum(-1), -2.0 * rays @ o, o @ o - radius**2
    disc = b * b - 4 * a * c
    return np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)


def front_cameras(width=80, height=60, f=100.0):
    cams = []
    for angle in (0.0, 0.4, -0.4):
        eye = np.array([2.5 * np.sin(angle), -0.5, -2.5 * np.cos(angle)])
        cams.append(Camera.look_at(eye, np.zeros(3), np.array([0.0, -1.0, 0.0]), f, f,
                                   (width - 1) / 2 + 0.3, (height - 1) / 2 - 0.2, width, height))
    return cams


def colour_of(cam: Camera, depth):
    """A smooth colour field of the world position, so fused colours can be checked."""
    X = cam.backproject(depth)
    return np.clip(0.5 + 0.8 * X, 0.0, 1.0) * (depth > 0)[..., None]


def twin_fuse(points, depths, cameras, colors, cfg):
    """Numpy float64 twin of Open3D's per-voxel integration for voxel centres ``points`` (N, 3)."""
    tsdf, weight, color = np.ones(len(points)), np.zeros(len(points)), np.zeros((len(points), 3))
    for depth, cam, image in zip(depths, cameras, colors):
        depth = np.where(depth <= cfg.depth_trunc, depth, 0.0)
        uv, z = cam.project(points)
        u, v = np.floor(uv[:, 0] + 0.5).astype(int), np.floor(uv[:, 1] + 0.5).astype(int)
        ok = (z > 0) & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
        d = np.zeros(len(points))
        d[ok] = depth[v[ok], u[ok]]
        ray = np.sqrt(1 + ((u - cam.cx) / cam.fx) ** 2 + ((v - cam.cy) / cam.fy) ** 2)
        sdf = (d - z) * ray
        upd = ok & (d > 0) & (sdf > -cfg.sdf_trunc)
        w = weight[upd]
        tsdf[upd] = (tsdf[upd] * w + np.minimum(1.0, sdf[upd] / cfg.sdf_trunc)) / (w + 1)
        color[upd] = (color[upd] * w[:, None] + image[v[upd], u[upd]]) / (w + 1)[:, None]
        weight[upd] = w + 1
    return tsdf, weight, color


@pytest.fixture(scope="module")
def sphere_scene():
    cams = front_cameras()
    depths = [sphere_depth(c, np.zeros(3), RADIUS) for c in cams]
    colors = [colour_of(c, d) for c, d in zip(cams, depths)]
    volume = fuse_tsdf(depths, cams, colors=colors, cfg=CFG)
    return cams, depths, colors, volume


def voxel_centres(volume):
    B = volume.brick_size
    local = np.stack(np.meshgrid(*[np.arange(B)] * 3, indexing="ij"), axis=-1)
    index = volume.bricks[:, None, None, None, :] * B + local[None]
    return ((index + 0.5) * volume.voxel_size).reshape(-1, 3)


def test_fusion_matches_numpy_twin(sphere_scene):
    cams, depths, colors, volume = sphere_scene
    tsdf, weight, color = twin_fuse(voxel_centres(volume), depths, cams, colors, CFG)
    assert weight.max() == 3 and (weight > 0).mean() > 0.3
    np.testing.assert_array_equal(volume.weight.reshape(-1), weight)
    np.testing.assert_allclose(volume.tsdf.reshape(-1), tsdf, atol=1e-12)
    np.testing.assert_allclose(volume.color.reshape(-1, 3), color, atol=1e-12)


def test_masks_and_depth_trunc_match_the_twin():
    cams = front_cameras()
    depths = [sphere_depth(c, np.zeros(3), RADIUS) for c in cams]
    masks = []
    for d in depths:
        m = np.ones(d.shape, dtype=bool)
        m[:, ::7] = False
        masks.append(m)
    cfg = TSDFConfig(voxel_size=0.02, sdf_trunc=0.06, depth_trunc=2.2)
    volume = fuse_tsdf(depths, cams, masks=masks, cfg=cfg)
    masked = [np.where(m, d, 0.0) for d, m in zip(depths, masks)]
    assert all((d > 2.2).any() and ((d > 0) & (d <= 2.2)).any() for d in depths)  # the cut-off bites
    tsdf, weight, _ = twin_fuse(voxel_centres(volume), masked, cams, [np.zeros(d.shape + (3,)) for d in depths], cfg)
    np.testing.assert_array_equal(volume.weight.reshape(-1), weight)
    np.testing.assert_allclose(volume.tsdf.reshape(-1), tsdf, atol=1e-12)
    assert volume.color is None


def test_bricks_cover_every_band_voxel(sphere_scene):
    cams, depths, colors, volume = sphere_scene
    # The dense lattice around the sphere: every voxel with |tsdf| < 1 must lie in an allocated brick.
    n = int(np.ceil(0.7 / CFG.voxel_size))
    idx = np.stack(np.meshgrid(*[np.arange(-n, n)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    tsdf, weight, _ = twin_fuse((idx + 0.5) * CFG.voxel_size, depths, cams, colors, CFG)
    band = idx[(weight > 0) & (np.abs(tsdf) < 1.0)]
    allocated = {tuple(b) for b in volume.bricks}
    missing = [tuple(b) for b in np.unique(np.floor_divide(band, volume.brick_size), axis=0) if tuple(b) not in allocated]
    assert len(band) > 1000 and missing == []


def test_mesh_lies_on_the_sphere(sphere_scene):
    *_, volume = sphere_scene
    mesh = mesh_from_tsdf(volume, CFG)
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert len(mesh.faces) > 2000
    assert np.abs(r - RADIUS).mean() < 0.2 * CFG.voxel_size
    assert np.abs(r - RADIUS).max() < 0.8 * CFG.voxel_size  # no skirts into unobserved space
    # outward winding: face normals point away from the centre
    assert (np.einsum("ij,ij->i", mesh.face_normals, mesh.triangles_center) > 0).mean() > 0.99
    # fused colour at the vertices equals the colour field at the surface to interpolation accuracy
    expected = np.clip(0.5 + 0.8 * mesh.vertices, 0, 1) * 255
    assert np.abs(mesh.visual.vertex_colors[:, :3] - expected).mean() < 3.0


def test_no_seams_between_chunks(sphere_scene):
    """One brick per chunk (many chunk borders) and one chunk for everything give the same mesh,
    and every edge is shared by at most two faces."""
    *_, volume = sphere_scene
    fine = mesh_from_tsdf(volume, TSDFConfig(**{**CFG.__dict__, "chunk_bricks": 1}))
    whole = mesh_from_tsdf(volume, TSDFConfig(**{**CFG.__dict__, "chunk_bricks": 16}))
    assert len(fine.faces) == len(whole.faces) and len(fine.vertices) == len(whole.vertices)
    np.testing.assert_allclose(np.sort(fine.vertices, axis=0), np.sort(whole.vertices, axis=0), atol=1e-12)
    for mesh in (fine, whole):
        _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
        assert counts.max() == 2
        boundary = counts == 1
        # the only open border is the rim of the observed cap: few edges compared with the surface
        assert boundary.sum() < 0.05 * len(counts)
    largest = max(len(part.faces) for part in whole.split(only_watertight=False))
    assert largest > 0.99 * len(whole.faces)  # the rest are slivers at the grazing silhouette


def test_noisy_depth_no_seams_and_manifold():
    """Noisy depth gives marching-cubes ambiguities (Lewiner's cube-interior vertices); the mesh is the
    same for any chunking and stays edge-manifold."""
    cams = front_cameras(width=160, height=120, f=200.0)
    rng = np.random.default_rng(5)
    depths = [np.where(d > 0, d + rng.normal(0, 0.6 * CFG.voxel_size, d.shape), 0.0)
              for d in (sphere_depth(c, np.zeros(3), RADIUS) for c in cams)]
    volume = fuse_tsdf(depths, cams, cfg=CFG)
    meshes = [mesh_from_tsdf(volume, TSDFConfig(**{**CFG.__dict__, "chunk_bricks": k})) for k in (1, 3, 16)]
    for mesh in meshes[1:]:
        assert len(mesh.faces) == len(meshes[0].faces) and len(mesh.vertices) == len(meshes[0].vertices)
        np.testing.assert_allclose(np.sort(mesh.vertices, axis=0), np.sort(meshes[0].vertices, axis=0), atol=1e-12)
    _, counts = np.unique(meshes[0].edges_sorted, axis=0, return_counts=True)
    assert counts.max() == 2
    r = np.linalg.norm(meshes[0].vertices, axis=1)
    assert np.abs(r - RADIUS).mean() < 0.5 * CFG.voxel_size


def test_unobserved_cells_make_no_faces():
    """A view that sees only the left half (mask) leaves no faces on the right half."""
    cams = front_cameras()
    depths = [sphere_depth(c, np.zeros(3), RADIUS) for c in cams[:1]]
    mask = np.zeros(depths[0].shape, dtype=bool)
    mask[:, :40] = True
    volume = fuse_tsdf(depths, cams[:1], masks=[mask], cfg=CFG)
    mesh = mesh_from_tsdf(volume, CFG)
    uv, _ = cams[0].project(mesh.vertices)
    assert len(mesh.faces) > 200 and uv[:, 0].max() < 40.5


def test_triangles_in_the_upper_boundary_face_keep_their_cell():
    # One cell whose sign pattern makes marching cubes put a triangle in the face z = 1 (found by
    # search): its centroid has z = 1 exactly, one past the last cell; it belongs to cell (0, 0, 0).
    vol = np.array([1, -1, -1, 1, -1, 1, -1, -1], dtype=np.float32).reshape(2, 2, 2)
    verts, tris, _, _ = marching_cubes(vol, 0.0)
    centroids = verts[tris].mean(axis=1)
    assert (centroids == 1.0).any(), "the fixture no longer has a face-lying triangle"
    assert (triangle_cells(verts, tris, (1, 1, 1)) == 0).all()
    # interior triangles keep the floor of their centroid
    inside = np.array([[0.2, 1.4, 2.7], [0.6, 1.5, 2.2], [0.4, 1.1, 2.9]])
    assert triangle_cells(inside, np.array([[0, 1, 2]]), (4, 4, 4)).tolist() == [[0, 1, 2]]


def test_component_filter():
    import trimesh

    big = trimesh.creation.icosphere(subdivisions=3)  # 1280 faces
    small = trimesh.creation.icosphere(subdivisions=1)  # 80 faces
    small.apply_translation([5, 0, 0])
    tiny = trimesh.creation.icosphere(subdivisions=0)  # 20 faces
    tiny.apply_translation([-5, 0, 0])
    both = trimesh.util.concatenate([big, small, tiny])
    assert len(filter_components(both, keep=1, min_faces=50).faces) == 1280
    assert len(filter_components(both, keep=0, min_faces=50).faces) == 1360
    assert len(filter_components(both, keep=0, min_faces=10).faces) == 1380
    assert len(filter_components(both, keep=2, min_faces=10).faces) == 1360


def test_bad_input_is_named():
    cams = front_cameras()
    depth = sphere_depth(cams[0], np.zeros(3), RADIUS)
    with pytest.raises(ValueError, match="depth 0 has shape"):
        fuse_tsdf([depth[:-1]], cams[:1], cfg=CFG)
    bad = depth.copy()
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        fuse_tsdf([bad], cams[:1], cfg=CFG)
    with pytest.raises(ValueError, match="no view has a valid depth"):
        fuse_tsdf([np.zeros_like(depth)], cams[:1], cfg=CFG)
    with pytest.raises(ValueError, match="max_voxels"):
        fuse_tsdf([depth], cams[:1], cfg=TSDFConfig(voxel_size=0.002, sdf_trunc=0.008, max_voxels=10_000))


def test_presets():
    assert tsdf_preset("2dgs_dtu").voxel_size == 0.004 and tsdf_preset("2dgs_dtu").depth_trunc == 3.0
    pgsr = tsdf_preset("pgsr_dtu")
    assert pgsr.voxel_size == 0.002 and pgsr.sdf_trunc == pytest.approx(4 * pgsr.voxel_size)
    assert (pgsr.keep_components, pgsr.min_component_faces) == (1, 50)  # the published largest-only filter
    assert (TSDFConfig().keep_components, TSDFConfig().min_component_faces) == (0, 500)  # every object
    with pytest.raises(ValueError, match="unknown TSDF preset"):
        tsdf_preset("nope")


def test_ply_round_trip_and_world_transform(sphere_scene, tmp_path):
    import trimesh

    *_, volume = sphere_scene
    mesh = mesh_from_tsdf(volume, CFG)
    scale_mat = np.diag([250.0, 250.0, 250.0, 1.0])
    scale_mat[:3, 3] = [10.0, -20.0, 600.0]
    world = mesh_to_world(mesh, scale_mat)
    np.testing.assert_allclose(world.vertices, mesh.vertices * 250.0 + [10.0, -20.0, 600.0])
    world.export(tmp_path / "mesh.ply")
    back = trimesh.load(tmp_path / "mesh.ply", process=False)
    np.testing.assert_allclose(back.vertices, world.vertices, rtol=1e-6)
    np.testing.assert_array_equal(back.faces, world.faces)
    np.testing.assert_array_equal(back.visual.vertex_colors, world.visual.vertex_colors)
