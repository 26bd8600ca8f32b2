"""Every constant that the paper or the references fix, with its source, and the presets.

One dataclass per stage. A preset is data: a mapping of overrides applied to the defaults
(see ``PRESETS`` and ``resolve``), never a code fork.

Sources are abbreviated: [paper] = ../shared/paper/DP-GS.tex; [method §x] / [renderer §x] /
[eval §x] / [data §x] = the sections of ../shared/reference/{method,renderer,evaluation,data}.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, is_dataclass, replace


@dataclass(frozen=True)
class RasterConfig:
    """Tile rasterizer constants (Inria 3DGS values, [renderer §3.6, §3.7])."""

    tile_size: int = 16  # BLOCK_X = BLOCK_Y = 16 [renderer §3.6]
    alpha_max: float = 0.99  # alpha = min(0.99, o * G) (Inria; gsplat uses 0.999) [renderer §3.7]
    alpha_min: float = 1.0 / 255.0  # skip a pair whose alpha < 1/255 [renderer §3.6]
    transmittance_min: float = 1e-4  # stop before the Gaussian that would push T below 1e-4 [renderer §3.6]
    low_pass: float = 0.3  # added to the diagonal of the 2-D covariance (EWA dilation) [renderer §3.6]
    fov_clamp: float = 1.3  # clamp x/z, y/z to +-1.3 tan(fov/2) in the EWA Jacobian [renderer §3.6]
    radius_sigmas: float = 3.0  # screen radius = ceil(3 sqrt(lambda_max)) [renderer §3.6]
    eigen_clamp: float = 0.1  # lambda = mid +- sqrt(max(0.1, mid^2 - det)) (Inria; gsplat 0.01) [renderer §3.7]
    mask_clamp_gradient: bool = True  # zero d alpha/d(o G) where the 0.99 clamp is active (gsplat) [renderer §3.7]
    depth_eps: float = 1e-8  # D = Dist / -(N . r + 1e-8) (PGSR) [method §2.2]


@dataclass(frozen=True)
class GaussianConfig:
    """Gaussian state."""

    sh_degree: int = 3  # maximum SH degree; PGSR uses 3 [method §2.7]
    initial_capacity: int = 4096


def as_dict(cfg) -> dict:
    """A config dataclass (possibly nested) as plain data, for metrics.json and checkpoints."""
    return asdict(cfg)


def override(cfg, changes: dict):
    """Apply a nested mapping of overrides to a (nested, frozen) config dataclass.

    Unknown keys raise ValueError naming the key, so that a typo in a preset cannot pass silently.
    """
    names = {f.name for f in fields(cfg)}
    updates = {}
    for key, value in changes.items():
        if key not in names:
            raise ValueError(f"{type(cfg).__name__} has no setting {key!r} (known: {', '.join(sorted(names))})")
        current = getattr(cfg, key)
        updates[key] = override(current, value) if is_dataclass(current) and isinstance(value, dict) else value
    return replace(cfg, **updates)

