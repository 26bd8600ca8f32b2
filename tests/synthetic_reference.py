"""numpy float64 twins of the synthetic-benchmark kernels (scenes/synthetic), used only by tests."""

import numpy as np

from scenes.synthetic.texture import HASH_MIX, HASH_PRIMES


def ray_mesh_depth(vertices, faces, camera, pixels, chunk=64):
    """Brute-force Moller-Trumbore: for (N, 2) integer pixels (i, j), the z-depth of the nearest
    triangle along the pixel ray (inf if none), that triangle's index (-1) and the second-nearest
    distinct hit depth (to tell ties apart)."""
    tri = camera.to_camera(vertices)[faces]  # (F, 3, 3)
    p0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    depth, face, second = [], [], []
    for lo in range(0, len(pixels), chunk):
        px = pixels[lo:lo + chunk].astype(np.float64)
        d = np.stack([(px[:, 0] - camera.cx) / camera.fx, (px[:, 1] - camera.cy) / camera.fy,
                      np.ones(len(px))], axis=1)[:, None, :]  # (n, 1, 3)
        pvec = np.cross(d, e2[None])
        det = np.sum(e1[None] * pvec, axis=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            tvec = -p0[None]
            u = np.sum(tvec * pvec, axis=-1) * inv
            qvec = np.cross(tvec, e1[None])
            v = np.sum(d * qvec, axis=-1) * inv
            t = np.sum(e2[None] * qvec, axis=-1) * inv
        hit = (np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
        t = np.where(hit, t, np.inf)
        order = np.argsort(t, axis=1)
        best = order[:, 0]
        depth.append(t[np.arange(len(px)), best])
        face.append(np.where(np.isfinite(depth[-1]), best, -1))
        second.append(t[np.arange(len(px)), order[:, 1]])
    return np.concatenate(depth), np.concatenate(face), np.concatenate(second)


def _hash_unit(ix, iy, iz, seed):
    u32 = lambda a: (np.asarray(a, dtype=np.int64) & 0xFFFFFFFF).astype(np.uint32)
    with np.errstate(over="ignore"):
        h = (u32(ix) * np.uint32(HASH_PRIMES[0])) ^ (u32(iy) * np.uint32(HASH_PRIMES[1])) \
            ^ (u32(iz) * np.uint32(HASH_PRIMES[2])) ^ (u32(seed) * np.uint32(HASH_PRIMES[3]))
        h ^= h >> np.uint32(16)
        h *= np.uint32(HASH_MIX[0])
        h ^= h >> np.uint32(15)
        h *= np.uint32(HASH_MIX[1])
        h ^= h >> np.uint32(16)
    return (h >> np.uint32(8)).astype(np.float64) / 16777216.0


def value_noise(p, seed):
    base = np.floor(p)
    f = p - base
    w = f * f * (3.0 - 2.0 * f)
    i = base.astype(np.int64)
    total = np.zeros(len(p))
    for corner in range(8):
        dx, dy, dz = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
        weight = (w[:, 0] if dx else 1 - w[:, 0]) * (w[:, 1] if dy else 1 - w[:, 1]) * (w[:, 2] if dz else 1 - w[:, 2])
        total += weight * _hash_unit(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz, seed)
    return total


def solid_albedo_reference(points, material, octaves):
    """(N, 3) points, one material row (8,) -> (N, 3) albedo (twin of texture.solid_albedo)."""
    q = np.asarray(points, dtype=np.float64) * material[4]
    seed = int(material[7]) * 101
    total, norm = np.zeros(len(q)), 0.0
    for o in range(octaves):
        total += 0.5 ** o * value_noise(q * 2.0 ** o, seed + 7 * o)
        norm += 0.5 ** o
    luminance = np.clip((total / norm - 0.5) * 3.0, -1.0, 1.0)
    tint = np.stack([value_noise(q, seed + k) for k in (1, 2, 3)], axis=1) - 0.5
    return np.clip(material[:3] * (1 + material[3] * luminance[:, None]) + 0.5 * material[3] * tint, 0.0, 1.0)


def perturb_reference(normals, rotvec, noise, rays):
    """Twin of degrade.perturb_normals: Rodrigues, tangent noise, mirror into the camera half-space."""
    theta = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    k = rotvec / np.maximum(theta, 1e-300)
    n = normals * np.cos(theta) + np.cross(k, normals) * np.sin(theta) \
        + k * np.sum(k * normals, axis=-1, keepdims=True) * (1 - np.cos(theta))
    n = n + noise - np.sum(noise * n, axis=-1, keepdims=True) * n
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    r = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    facing = np.sum(n * r, axis=-1, keepdims=True)
    n = np.where(facing > 0, n - 2 * facing * r, n)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def read_ply_xyz(path):
    """x, y, z (float32) of a binary little-endian PLY with only float/uchar vertex properties."""
    with open(path, "rb") as f:
        header = []
        while not header or header[-1] != "end_header":
            header.append(f.readline().decode("ascii").strip())
        count = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
        props = [h.split() for h in header if h.startswith("property")]
        dtype = [(p[2], {"float": "<f4", "uchar": "u1", "double": "<f8"}[p[1]]) for p in props]
        data = np.frombuffer(f.read(), dtype=dtype, count=count)
    return np.stack([data["x"], data["y"], data["z"]], axis=1).astype(np.float64), data
