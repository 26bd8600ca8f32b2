"""Per-Gaussian projection: EWA screen covariance, conic, radius, tile rectangle, SH colour,
camera-space normal and plane distance. Differentiated by Taichi's autodiff (static loops only).

Units: means in scene units, mean2d in pixels (pixel centres at integers), depth = camera z.
"""


import functools

import taichi as ti

from dpgs_ti.config import RasterConfig

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


@ti.func
def sh_basis(d):
    """The 16 real SH basis values (3DGS ordering and signs) of a unit direction d."""
    x, y, z = d[0], d[1], d[2]
    xx, yy, zz = x * x, y * y, z * z
    return ti.Vector(
        [
            SH_C0,
            -SH_C1 * y,
            SH_C1 * z,
            -SH_C1 * x,
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]
    )


@ti.func
def quat_to_rotmat(q):
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ti.Matrix(
        [
            [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
            [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
            [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
        ]
    )


@ti.func
def rotate(R, v):
    """R @ v written out: Taichi's reverse pass of the generic matrix-vector product reads its
    accumulator before storing it (harmless, but it floods the log with warnings)."""
    return ti.Vector([R[0, 0] * v[0] + R[0, 1] * v[1] + R[0, 2] * v[2],
                      R[1, 0] * v[0] + R[1, 1] * v[1] + R[1, 2] * v[2],
                      R[2, 0] * v[0] + R[2, 1] * v[1] + R[2, 2] * v[2]])


@functools.cache
def projection_kernel(cfg: RasterConfig, n_sh: int, color: bool = True):
    """The projection kernel for one rasterizer config and SH size (compiled once per process);
    ``color`` False skips the SH colour (renders that blend geometry only)."""
    tile = cfg.tile_size

    @ti.kernel
    def project(
        n: ti.i32,
        slot: ti.i32,
        mean: ti.template(),
        quat: ti.template(),
        log_scale: ti.template(),
        opacity_logit: ti.template(),
        sh: ti.template(),
        p_mean2d: ti.template(),
        p_conic: ti.template(),
        p_opacity: ti.template(),
        p_color: ti.template(),
        p_normal: ti.template(),
        p_dist: ti.template(),
        p_depth: ti.template(),
        p_radius: ti.template(),
        p_rect: ti.template(),
        R: ti.math.mat3,
        t: ti.math.vec3,
        center: ti.math.vec3,
        intrinsics: ti.math.vec4,  # fx, fy, cx, cy
        width: ti.i32,
        height: ti.i32,
        near: float,
        far: float,
        sh_active: ti.i32,
    ):
        # Taichi's autodiff wants a kernel body made only of loops: per-camera values live inside.
        for i in range(n):
            fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
            lim_x = cfg.fov_clamp * 0.5 * width / fx
            lim_y = cfg.fov_clamp * 0.5 * height / fy
            tiles_x = (width + tile - 1) // tile
            tiles_y = (height + tile - 1) // tile
            mu = mean[i]
            pc = rotate(R, mu) + t
            if pc[2] > near and pc[2] < far:
                q = quat[i]
                q = q / q.norm()
                Rg = quat_to_rotmat(q)
                ls = log_scale[i]
                s = ti.exp(ls)
                M = Rg @ ti.Matrix([[s[0], 0.0, 0.0], [0.0, s[1], 0.0], [0.0, 0.0, s[2]]])
                Sc = R @ (M @ M.transpose()) @ R.transpose()
                z = pc[2]
                tx = ti.min(lim_x, ti.max(-lim_x, pc[0] / z)) * z
                ty = ti.min(lim_y, ti.max(-lim_y, pc[1] / z)) * z
                J = ti.Matrix([[fx / z, 0.0, -fx * tx / (z * z)], [0.0, fy / z, -fy * ty / (z * z)]])
                cov = J @ Sc @ J.transpose()
                a = cov[0, 0] + cfg.low_pass
                b = cov[0, 1]
                c = cov[1, 1] + cfg.low_pass
                det = a * c - b * b
                m2 = ti.Vector([fx * pc[0] / z + cx, fy * pc[1] / z + cy])
                mid = 0.5 * (a + c)
                lam = mid + ti.sqrt(ti.max(cfg.eigen_clamp, mid * mid - det))
                r = ti.cast(ti.ceil(cfg.radius_sigmas * ti.sqrt(lam)), ti.i32)
                x0 = ti.max(0, ti.cast(ti.floor((m2[0] - r) / tile), ti.i32))
                x1 = ti.min(tiles_x - 1, ti.cast(ti.floor((m2[0] + r) / tile), ti.i32))
                y0 = ti.max(0, ti.cast(ti.floor((m2[1] - r) / tile), ti.i32))
                y1 = ti.min(tiles_y - 1, ti.cast(ti.floor((m2[1] + r) / tile), ti.i32))
                if x0 > x1 or y0 > y1 or det <= 0.0:
                    r = 0
                p_radius[slot, i] = r
                p_rect[slot, i] = ti.Vector([x0, y0, x1, y1])
                p_mean2d[slot, i] = m2
                p_conic[slot, i] = ti.Vector([c / det, -b / det, a / det])
                p_depth[slot, i] = z
                p_opacity[slot, i] = 1.0 / (1.0 + ti.exp(-opacity_logit[i]))
                if ti.static(color):
                    # colour: SH evaluated in the direction from the camera centre to the mean
                    dvec = mu - center
                    dirn = dvec / dvec.norm()
                    basis = sh_basis(dirn)
                    rgb = ti.Vector([0.5, 0.5, 0.5])
                    for k in ti.static(range(n_sh)):
                        if k < (sh_active + 1) * (sh_active + 1):
                            rgb += basis[k] * ti.Vector([sh[i][k, 0], sh[i][k, 1], sh[i][k, 2]])
                    p_color[slot, i] = ti.max(rgb, 0.0)
                # planar normal: the axis of the smallest scale, flipped to face the camera
                axis = 0
                if ls[1] < ls[axis]:
                    axis = 1
                if ls[2] < ls[axis]:
                    axis = 2
                nw = ti.select(axis == 0, ti.Vector([Rg[0, 0], Rg[1, 0], Rg[2, 0]]),
                               ti.select(axis == 1, ti.Vector([Rg[0, 1], Rg[1, 1], Rg[2, 1]]),
                                         ti.Vector([Rg[0, 2], Rg[1, 2], Rg[2, 2]])))
                nc = rotate(R, nw)
                nc *= ti.select(nc.dot(pc) > 0.0, -1.0, 1.0)
                p_normal[slot, i] = nc
                p_dist[slot, i] = -nc.dot(pc)
            else:
                p_radius[slot, i] = 0
                p_rect[slot, i] = ti.Vector([0, 0, -1, -1])
                p_mean2d[slot, i] = ti.Vector([0.0, 0.0])
                p_conic[slot, i] = ti.Vector([0.0, 0.0, 0.0])
                p_depth[slot, i] = pc[2]
                p_opacity[slot, i] = 0.0
                p_color[slot, i] = ti.Vector([0.0, 0.0, 0.0])
                p_normal[slot, i] = ti.Vector([0.0, 0.0, 0.0])
                p_dist[slot, i] = 0.0

    return project
