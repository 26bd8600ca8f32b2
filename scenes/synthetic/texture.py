"""Solid 3-D procedural albedo: hashed value noise, summed over octaves (Taichi functions).

The albedo depends only on the world position and the material, so every view sees the same
texture on a surface point (what multi-view matching needs), and SIFT finds corners at all
octaves. ``tests/synthetic_reference.py`` holds the numpy float64 twin (``solid_albedo_reference``).

A material is one row of 8 numbers (see ``Material.row``):
    r, g, b       base albedo in [0, 1]
    amplitude     relative luminance variation (0 = flat colour, 0.05 = "low texture")
    frequency     cycles per scene unit of the coarsest octave (1 / feature size)
    specular      Blinn-Phong specular strength (0 = matte)
    shininess     Blinn-Phong exponent
    seed          selects an independent noise pattern
"""


from dataclasses import dataclass

import numpy as np
import taichi as ti

MATERIAL_WIDTH = 8

# Multipliers of the integer hash (odd 32-bit constants) and of the mixing steps (lowbias32).
HASH_PRIMES = (0x8DA6B343, 0xD8163841, 0xCB1AB31F, 0x165667B1)
HASH_MIX = (0x7FEB352D, 0x846CA68B)


@dataclass(frozen=True)
class Material:
    """Surface appearance of one object (see the module docstring for the meaning of each value)."""

    albedo: tuple
    amplitude: float
    feature_size: float  # scene units per cycle of the coarsest octave
    specular: float = 0.0
    shininess: float = 32.0

    def row(self, seed: int) -> np.ndarray:
        if not all(0.0 <= c <= 1.0 for c in self.albedo):
            raise ValueError(f"material albedo {self.albedo} is outside [0, 1]")
        if self.feature_size <= 0:
            raise ValueError(f"material feature_size must be positive, got {self.feature_size}")
        return np.array([*self.albedo, self.amplitude, 1.0 / self.feature_size, self.specular,
                         self.shininess, float(seed)], dtype=np.float64)


@ti.func
def hash_unit(ix: ti.i32, iy: ti.i32, iz: ti.i32, seed: ti.i32) -> ti.f32:
    """A uniform pseudo-random number in [0, 1) per integer lattice point and seed."""
    h = (ti.cast(ix, ti.u32) * ti.u32(HASH_PRIMES[0])) ^ (ti.cast(iy, ti.u32) * ti.u32(HASH_PRIMES[1])) \
        ^ (ti.cast(iz, ti.u32) * ti.u32(HASH_PRIMES[2])) ^ (ti.cast(seed, ti.u32) * ti.u32(HASH_PRIMES[3]))
    h ^= h >> ti.u32(16)
    h *= ti.u32(HASH_MIX[0])
    h ^= h >> ti.u32(15)
    h *= ti.u32(HASH_MIX[1])
    h ^= h >> ti.u32(16)
    return ti.cast(h >> ti.u32(8), ti.f32) / 16777216.0


@ti.func
def value_noise(p, seed: ti.i32):
    """Trilinear interpolation (smoothstep weights) of lattice hashes; p is a 3-vector, result in [0, 1)."""
    base = ti.floor(p)
    f = p - base
    w = f * f * (3.0 - 2.0 * f)
    ix, iy, iz = ti.cast(base[0], ti.i32), ti.cast(base[1], ti.i32), ti.cast(base[2], ti.i32)
    total = 0.0 * p[0]
    for corner in ti.static(range(8)):
        dx, dy, dz = corner & 1, (corner >> 1) & 1, (corner >> 2) & 1
        weight = (w[0] if dx else 1.0 - w[0]) * (w[1] if dy else 1.0 - w[1]) * (w[2] if dz else 1.0 - w[2])
        total += weight * hash_unit(ix + dx, iy + dy, iz + dz, seed)
    return total


@ti.func
def octave_noise(p, seed: ti.i32, octaves: ti.template()):
    """Sum of value noise over octaves (frequency x2, amplitude /2), normalised to [0, 1)."""
    total = 0.0 * p[0]
    norm = 0.0
    for o in ti.static(range(octaves)):
        a = 0.5 ** o
        total += a * value_noise(p * (2.0 ** o), seed + 7 * o)
        norm += a
    return total / norm


@ti.func
def solid_albedo(p, material, octaves: ti.template()):
    """Albedo (3-vector in [0, 1]) at world point p for a material row (8-vector)."""
    q = p * material[4]
    seed = ti.cast(material[7], ti.i32) * 101
    # Value-noise sums concentrate around 0.5 (std about 0.1); stretch so that amplitude is the swing.
    luminance = ti.math.clamp((octave_noise(q, seed, octaves) - 0.5) * 3.0, -1.0, 1.0)
    tint = ti.Vector([value_noise(q, seed + 1), value_noise(q, seed + 2), value_noise(q, seed + 3)]) - 0.5
    base = ti.Vector([material[0], material[1], material[2]])
    return ti.math.clamp(base * (1.0 + material[3] * luminance) + 0.5 * material[3] * tint, 0.0, 1.0)
