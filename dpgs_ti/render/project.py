"""Per-Gaussian projection: EWA screen covariance, conic, radius, tile rectangle, SH colour,
camera-space normal and plane distance, in three kernels with reverse passes: two hand-written,
one (the plane) Taichi's autodiff (projection_kernel says why).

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
def sh_basis_gradient(d):
    """d sh_basis(d) / d d, (16, 3): row k the gradient of basis value k (sh_basis' order)."""
    x, y, z = d[0], d[1], d[2]
    xx, yy, zz = x * x, y * y, z * z
    return ti.Matrix(
        [
            [0.0, 0.0, 0.0],
            [0.0, -SH_C1, 0.0],
            [0.0, 0.0, SH_C1],
            [-SH_C1, 0.0, 0.0],
            [SH_C2[0] * y, SH_C2[0] * x, 0.0],
            [0.0, SH_C2[1] * z, SH_C2[1] * y],
            [-2.0 * SH_C2[2] * x, -2.0 * SH_C2[2] * y, 4.0 * SH_C2[2] * z],
            [SH_C2[3] * z, 0.0, SH_C2[3] * x],
            [2.0 * SH_C2[4] * x, -2.0 * SH_C2[4] * y, 0.0],
            [6.0 * SH_C3[0] * x * y, 3.0 * SH_C3[0] * (xx - yy), 0.0],
            [SH_C3[1] * y * z, SH_C3[1] * x * z, SH_C3[1] * x * y],
            [-2.0 * SH_C3[2] * x * y, SH_C3[2] * (4.0 * zz - xx - 3.0 * yy), 8.0 * SH_C3[2] * y * z],
            [-6.0 * SH_C3[3] * x * z, -6.0 * SH_C3[3] * y * z, SH_C3[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy)],
            [SH_C3[4] * (4.0 * zz - 3.0 * xx - yy), -2.0 * SH_C3[4] * x * y, 8.0 * SH_C3[4] * x * z],
            [2.0 * SH_C3[5] * x * z, -2.0 * SH_C3[5] * y * z, SH_C3[5] * (xx - yy)],
            [3.0 * SH_C3[6] * (xx - yy), -6.0 * SH_C3[6] * x * y, 0.0],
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


@ti.func
def quat_to_rotmat_vjp(q, G):
    """The gradient with respect to a unit quaternion q (w, x, y, z) of sum(G * quat_to_rotmat(q))."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return 2.0 * ti.Vector([
        -z * G[0, 1] + y * G[0, 2] + z * G[1, 0] - x * G[1, 2] - y * G[2, 0] + x * G[2, 1],
        y * G[0, 1] + z * G[0, 2] + y * G[1, 0] - 2.0 * x * G[1, 1] - w * G[1, 2] + z * G[2, 0] + w * G[2, 1]
        - 2.0 * x * G[2, 2],
        -2.0 * y * G[0, 0] + x * G[0, 1] + w * G[0, 2] + x * G[1, 0] + z * G[1, 2] - w * G[2, 0] + z * G[2, 1]
        - 2.0 * y * G[2, 2],
        -2.0 * z * G[0, 0] - w * G[0, 1] + x * G[0, 2] + w * G[1, 0] - 2.0 * z * G[1, 1] + y * G[1, 2]
        + x * G[2, 0] + y * G[2, 1],
    ])


@ti.func
def visible_depth(z, near, far):
    return z > near and z < far


@ti.func
def scaled_rotation(q_unit, s):
    """M = R(q) diag(s): the world covariance is M M^T."""
    Rg = quat_to_rotmat(q_unit)
    return Rg @ ti.Matrix([[s[0], 0.0, 0.0], [0.0, s[1], 0.0], [0.0, 0.0, s[2]]])


@ti.func
def clamped_ratios(pc, lim):
    """(x/z, y/z) of a camera-space point, clamped to the widened field of view (3DGS)."""
    return ti.min(lim, ti.max(-lim, ti.Vector([pc[0], pc[1]]) / pc[2]))


@ti.func
def ewa_jacobian(z, uv, fx, fy):
    """The Jacobian of the pinhole projection at depth z and clamped ratios uv."""
    return ti.Matrix([[fx / z, 0.0, -fx * uv[0] / z], [0.0, fy / z, -fy * uv[1] / z]])


@functools.cache
def projection_kernel(cfg: RasterConfig, n_sh: int, color: bool = True):
    """The projection for one rasterizer config and SH size (compiled once per process), as one
    function of the store, the projected buffers, the slot, the camera and the SH degree; ``color``
    False skips the SH colour (renders that blend geometry only).

    It runs three kernels: the screen footprint (mean2d, conic, opacity, depth, radius, tile
    rectangle) with a hand-written reverse pass (``footprint_backward``), the SH colour, also with
    one (``sh_colour_backward``), and the plane (normal, distance), which Taichi differentiates.
    Taichi's reverse pass of the covariance chain took about 110 s of CPU to compile (of the whole
    projection, one kernel then: 170 s, most of a renderer's first use); the hand-written one
    compiles in seconds; that of the SH colour runs 3x faster than Taichi's. tests/test_render_grad.py
    checks all of them against finite differences, and the SH colour's against Taichi's.
    """
    tile = cfg.tile_size

    @ti.func
    def fov_limits(intrinsics, width, height):
        return ti.Vector([cfg.fov_clamp * 0.5 * width / intrinsics[0], cfg.fov_clamp * 0.5 * height / intrinsics[1]])

    @ti.func
    def screen_covariance(T, M):
        """(a, b, c) of the 2-D covariance T M M^T T^T, the low-pass filter added to its diagonal."""
        cov = T @ (M @ M.transpose()) @ T.transpose()
        return ti.Vector([cov[0, 0] + cfg.low_pass, cov[0, 1], cov[1, 1] + cfg.low_pass])

    @ti.kernel
    def footprint(n: ti.i32, slot: ti.i32, mean: ti.template(), quat: ti.template(), log_scale: ti.template(),
                  opacity_logit: ti.template(), p_mean2d: ti.template(), p_conic: ti.template(),
                  p_opacity: ti.template(), p_depth: ti.template(), p_radius: ti.template(), p_rect: ti.template(),
                  R: ti.math.mat3, t: ti.math.vec3, intrinsics: ti.math.vec4, width: ti.i32, height: ti.i32,
                  near: float, far: float):
        for i in range(n):
            fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
            lim = fov_limits(intrinsics, width, height)
            tiles_x = (width + tile - 1) // tile
            tiles_y = (height + tile - 1) // tile
            pc = rotate(R, mean[i]) + t
            if visible_depth(pc[2], near, far):
                q = quat[i]
                M = scaled_rotation(q / q.norm(), ti.exp(log_scale[i]))
                T = ewa_jacobian(pc[2], clamped_ratios(pc, lim), fx, fy) @ R
                a, b, c = screen_covariance(T, M)
                det = a * c - b * b
                z = pc[2]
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
            else:
                p_radius[slot, i] = 0
                p_rect[slot, i] = ti.Vector([0, 0, -1, -1])
                p_mean2d[slot, i] = ti.Vector([0.0, 0.0])
                p_conic[slot, i] = ti.Vector([0.0, 0.0, 0.0])
                p_depth[slot, i] = pc[2]
                p_opacity[slot, i] = 0.0

    @ti.kernel
    def footprint_backward(n: ti.i32, slot: ti.i32, mean: ti.template(), quat: ti.template(),
                           log_scale: ti.template(), opacity_logit: ti.template(), g_mean: ti.template(),
                           g_quat: ti.template(), g_log_scale: ti.template(), g_opacity_logit: ti.template(),
                           g_mean2d: ti.template(), g_conic: ti.template(), g_opacity: ti.template(),
                           R: ti.math.mat3, t: ti.math.vec3, intrinsics: ti.math.vec4, width: ti.i32, height: ti.i32,
                           near: float, far: float):
        """Reverse pass of ``footprint``: the store's gradients += those of mean2d, conic and opacity
        (depth, radius and the rectangle carry none), the forward recomputed in registers. It leaves
        mean2d.grad as it is: densification reads it after the backward (Taichi's own reverse pass of
        a kernel that stores mean2d zeroed it, and with it the gradient criterion of densification)."""
        for i in range(n):
            fx, fy = intrinsics[0], intrinsics[1]
            lim = fov_limits(intrinsics, width, height)
            pc = rotate(R, mean[i]) + t
            if visible_depth(pc[2], near, far):
                q = quat[i]
                q_norm = q.norm()
                q_unit = q / q_norm
                s = ti.exp(log_scale[i])
                M = scaled_rotation(q_unit, s)
                uv = clamped_ratios(pc, lim)
                T = ewa_jacobian(pc[2], uv, fx, fy) @ R
                a, b, c = screen_covariance(T, M)
                det = a * c - b * b
                z = pc[2]
                # conic = (c, -b, a) / det  ->  (a, b, c)
                gc = g_conic[slot, i]
                inv_det2 = 1.0 / (det * det)
                g_a = (-c * c * gc[0] + b * c * gc[1] - b * b * gc[2]) * inv_det2
                g_b = (2.0 * b * c * gc[0] - (a * c + b * b) * gc[1] + 2.0 * a * b * gc[2]) * inv_det2
                g_c = (-b * b * gc[0] + a * b * gc[1] - a * a * gc[2]) * inv_det2
                # cov = T M M^T T^T, T = J R: with Gs = G + G^T of dL/dcov (b is cov[0, 1] only),
                # dL/dM = T^T Gs T M and dL/dJ = Gs J Sc (Sc = R M M^T R^T)
                Gs = ti.Matrix([[2.0 * g_a, g_b], [g_b, 2.0 * g_c]])
                g_M = T.transpose() @ Gs @ T @ M
                g_J = Gs @ T @ (M @ M.transpose()) @ R.transpose()
                # M = R(q) diag(s)
                Rg = quat_to_rotmat(q_unit)
                g_R = ti.Matrix([[g_M[r, k] * s[k] for k in ti.static(range(3))] for r in ti.static(range(3))])
                g_s = ti.Vector([g_M[0, k] * Rg[0, k] + g_M[1, k] * Rg[1, k] + g_M[2, k] * Rg[2, k]
                                 for k in ti.static(range(3))])
                g_q_unit = quat_to_rotmat_vjp(q_unit, g_R)
                g_quat[i] += (g_q_unit - q_unit * q_unit.dot(g_q_unit)) / q_norm
                g_log_scale[i] += g_s * s
                # J = [[fx/z, 0, -fx u/z], [0, fy/z, -fy v/z]], u and v the clamped x/z and y/z
                g_pc = ti.Vector([0.0, 0.0, -(fx * g_J[0, 0] + fy * g_J[1, 1]) / (z * z)])
                for k in ti.static(range(2)):
                    focal = intrinsics[k]
                    g_pc[2] += focal * uv[k] * g_J[k, 2] / (z * z)
                    g_ratio = -focal * g_J[k, 2] / z
                    if ti.abs(pc[k] / z) < lim[k]:  # u = pc[k] / z; clamped, it is a constant
                        g_pc[k] += g_ratio / z
                        g_pc[2] -= g_ratio * pc[k] / (z * z)
                # mean2d = (fx x / z + cx, fy y / z + cy)
                gm = g_mean2d[slot, i]
                g_pc[0] += gm[0] * fx / z
                g_pc[1] += gm[1] * fy / z
                g_pc[2] -= (gm[0] * fx * pc[0] + gm[1] * fy * pc[1]) / (z * z)
                g_mean[i] += rotate(R.transpose(), g_pc)
                o = 1.0 / (1.0 + ti.exp(-opacity_logit[i]))
                g_opacity_logit[i] += g_opacity[slot, i] * o * (1.0 - o)

    @ti.ad.grad_replaced
    def footprint_pass(n, slot, store_fields, proj_fields, camera_args):
        footprint(n, slot, *store_fields, *proj_fields, *camera_args)

    @ti.ad.grad_for(footprint_pass)
    def footprint_pass_grad(n, slot, store_fields, proj_fields, camera_args):
        p_mean2d, p_conic, p_opacity = proj_fields[:3]
        footprint_backward(n, slot, *store_fields, *(f.grad for f in store_fields), p_mean2d.grad, p_conic.grad,
                           p_opacity.grad, *camera_args)

    @ti.kernel
    def sh_colour(n: ti.i32, slot: ti.i32, mean: ti.template(), sh: ti.template(), p_color: ti.template(),
                  R: ti.math.mat3, t: ti.math.vec3, center: ti.math.vec3, near: float, far: float,
                  sh_active: ti.i32):
        for i in range(n):
            mu = mean[i]
            if visible_depth((rotate(R, mu) + t)[2], near, far):
                # SH evaluated in the direction from the camera centre to the mean
                dvec = mu - center
                basis = sh_basis(dvec / dvec.norm())
                rgb = ti.Vector([0.5, 0.5, 0.5])
                for k in ti.static(range(n_sh)):
                    if k < (sh_active + 1) * (sh_active + 1):
                        rgb += basis[k] * ti.Vector([sh[i][k, 0], sh[i][k, 1], sh[i][k, 2]])
                p_color[slot, i] = ti.max(rgb, 0.0)
            else:
                p_color[slot, i] = ti.Vector([0.0, 0.0, 0.0])

    @ti.kernel
    def sh_colour_backward(n: ti.i32, slot: ti.i32, mean: ti.template(), sh: ti.template(), p_color: ti.template(),
                           g_mean: ti.template(), g_sh: ti.template(), R: ti.math.mat3, t: ti.math.vec3,
                           center: ti.math.vec3, near: float, far: float, sh_active: ti.i32):
        """sh_colour's reverse pass: p_color.grad -> sh.grad and mean.grad (through the viewing
        direction), added to them. Taichi's reverse pass of sh_colour took 3x as long (7.1-7.4
        against 2.2 ms per call on a trained store of 58K Gaussians, degree 3;
        docs/benchmark/speed/README.md, session 15)."""
        for i in range(n):
            mu = mean[i]
            if visible_depth((rotate(R, mu) + t)[2], near, far):
                dvec = mu - center
                length = dvec.norm()
                d = dvec / length
                basis = sh_basis(d)
                # colour = max(rgb, 0): no gradient where it clamped (rgb > 0 exactly where colour > 0)
                colour, g = p_color[slot, i], p_color.grad[slot, i]
                for ch in ti.static(range(3)):
                    g[ch] = ti.select(colour[ch] > 0.0, g[ch], 0.0)
                jac = sh_basis_gradient(d)
                g_d = ti.Vector([0.0, 0.0, 0.0])
                for k in ti.static(range(n_sh)):
                    if k < (sh_active + 1) * (sh_active + 1):
                        c_k = ti.Vector([sh[i][k, 0], sh[i][k, 1], sh[i][k, 2]])
                        g_d += c_k.dot(g) * ti.Vector([jac[k, 0], jac[k, 1], jac[k, 2]])
                        for ch in ti.static(range(3)):
                            g_sh[i][k, ch] = g_sh[i][k, ch] + basis[k] * g[ch]
                # d = dvec / |dvec|: the Jacobian (I - d d^T) / |dvec|
                g_mean[i] = g_mean[i] + (g_d - d * d.dot(g_d)) / length

    @ti.ad.grad_replaced
    def sh_colour_pass(n, slot, mean, sh, p_color, camera_args):
        sh_colour(n, slot, mean, sh, p_color, *camera_args)

    @ti.ad.grad_for(sh_colour_pass)
    def sh_colour_pass_grad(n, slot, mean, sh, p_color, camera_args):
        sh_colour_backward(n, slot, mean, sh, p_color, mean.grad, sh.grad, *camera_args)

    @ti.kernel
    def plane(n: ti.i32, slot: ti.i32, mean: ti.template(), quat: ti.template(), log_scale: ti.template(),
              p_normal: ti.template(), p_dist: ti.template(), R: ti.math.mat3, t: ti.math.vec3, near: float,
              far: float):
        for i in range(n):
            pc = rotate(R, mean[i]) + t
            if visible_depth(pc[2], near, far):
                # planar normal: the axis of the smallest scale, flipped to face the camera
                q = quat[i]
                Rg = quat_to_rotmat(q / q.norm())
                ls = log_scale[i]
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
                p_normal[slot, i] = ti.Vector([0.0, 0.0, 0.0])
                p_dist[slot, i] = 0.0

    def project(store, proj, slot, camera, sh_active):
        """Projects the live Gaussians of ``store`` (GaussianStore) seen by ``camera`` into slot
        ``slot`` of ``proj`` (ProjectedBuffers), with SH colours up to degree ``sh_active``."""
        n = store.count
        R, t, center = ti.math.mat3(camera.R), ti.math.vec3(camera.t), ti.math.vec3(camera.center)
        intrinsics = ti.math.vec4(camera.fx, camera.fy, camera.cx, camera.cy)
        footprint_pass(n, slot, store.footprint_parameters(), proj.footprint_outputs(),
                       (R, t, intrinsics, camera.width, camera.height, camera.near, camera.far))
        if color:
            sh_colour_pass(n, slot, store.mean, store.sh, proj.color, (R, t, center, camera.near, camera.far, sh_active))
        plane(n, slot, store.mean, store.quat, store.log_scale, proj.normal, proj.dist, R, t, camera.near, camera.far)

    # for tests/test_render_grad.py: the hand-written reverse pass against Taichi's of the same kernel
    project.sh_colour, project.sh_colour_backward = sh_colour, sh_colour_backward
    return project
