"""The resolution rule (dpgs_ti/resolution.py): every converted pixel setting keeps its physical
size (its size at the object's depth) and the TSDF lengths keep their size in pixel footprints when
the same cameras train at 800x600 and at 400x300, on the DTU-like rig and on statue_360's
360-degree ring; the paper preset is left as published."""

import numpy as np
import pytest

from dpgs_ti.config import PRESETS, DensifyConfig, TrainConfig, override, resolve
from dpgs_ti.resolution import apply_pixel_rule, pixel_footprint
from scenes.synthetic.rig import dtu_cameras, ring_cameras

FOCAL = override(TrainConfig(), {"pixel_rule": {"rule": "focal"}})


def dtu_rig(width, height):
    """The small-overlap views of the synthetic DTU rig in a unit frame (radius 131 mm, as
    textured_object's), so that the reference footprint applies."""
    cams = dtu_cameras(np.zeros(3), width, height, np.random.default_rng(0))
    return [cams[i].transformed(131.38, np.zeros(3)) for i in (22, 25, 28)]


def statue_rig(width, height):
    """statue_360's two camera rings, unit frame = the cameras' bounding sphere x 1.1."""
    cams = ring_cameras(width, height, np.random.default_rng(0))
    centres = np.stack([c.center for c in cams])
    centre = centres.mean(axis=0)
    return [c.transformed(1.1 * np.linalg.norm(centres - centre, axis=1).max(), centre) for c in cams]


def physical_sizes(cfg: TrainConfig, footprint: float) -> dict:
    """Each converted setting as a length at the object's depth (scene units), ``footprint`` the
    size of one training pixel there; the edge threshold as a relative depth change per length."""
    c, e, d = cfg.confidence, cfg.edges, cfg.densify
    return {"C_geo cut-off": c.max_reprojection_px * c.error_unit_px * footprint,
            "NCC patch side": (2 * c.patch_radius + 1) * footprint,
            "propagation reach": cfg.propagation.iterations * footprint,
            "L_ds partner radius": e.partner_radius * footprint,
            "normal-edge dilation": e.normal_edge_dilation * footprint,
            "abnormal-edge slope": e.depth_relative_step / footprint,
            "AbsGS split radius": d.abs_split_min_radius_px * footprint}


def tsdf_in_footprints(cfg: TrainConfig, footprint: float) -> tuple:
    """The TSDF lengths follow the pixel footprint instead (views must average within a voxel and
    the truncation must cover their disagreement, both a matter of training pixels)."""
    return cfg.tsdf.voxel_size / footprint, cfg.tsdf.sdf_trunc / footprint


# integer settings are rounded to whole training pixels: their size may move by up to one pixel
# (the patch side by two: it is odd) of the coarser resolution
INTEGER = {"NCC patch side": 2.0, "propagation reach": 1.0, "L_ds partner radius": 1.0, "normal-edge dilation": 1.0}


@pytest.mark.parametrize("rig", [dtu_rig, statue_rig], ids=["dtu_rig", "statue_360"])
def test_each_rule_keeps_its_physical_size_across_resolutions(rig):
    fine_cams, coarse_cams = rig(800, 600), rig(400, 300)
    fine, coarse = apply_pixel_rule(FOCAL, fine_cams), apply_pixel_rule(FOCAL, coarse_cams)
    f_fine, f_coarse = pixel_footprint(fine_cams), pixel_footprint(coarse_cams)
    assert f_coarse == pytest.approx(2 * f_fine, rel=0.01)  # the same cameras at half the pixels
    s_fine, s_coarse = physical_sizes(fine, f_fine), physical_sizes(coarse, f_coarse)
    for name in s_fine:
        if name in INTEGER:
            assert abs(s_coarse[name] - s_fine[name]) <= INTEGER[name] * f_coarse * (1 + 1e-9), name
        else:
            assert s_coarse[name] == pytest.approx(s_fine[name], rel=0.01), name
    np.testing.assert_allclose(tsdf_in_footprints(coarse, f_coarse), tsdf_in_footprints(fine, f_fine), rtol=1e-9)
    # converted, not left in training pixels: the unconverted constants would halve in size
    raw = physical_sizes(TrainConfig(), f_coarse)
    assert raw["C_geo cut-off"] == pytest.approx(2 * physical_sizes(TrainConfig(), f_fine)["C_geo cut-off"])
    assert abs(s_coarse["C_geo cut-off"] - s_fine["C_geo cut-off"]) < 0.1 * s_fine["C_geo cut-off"]


def test_at_the_reference_camera_the_rule_gives_the_published_constants():
    """DTU's rig at 800x600 (fx = 1446 px): every converted setting is (almost) the paper's."""
    cfg = apply_pixel_rule(FOCAL, dtu_rig(800, 600))
    paper = TrainConfig()
    assert cfg.pixel_rule.pixel_scale == pytest.approx(1.0)
    assert cfg.confidence.patch_radius == paper.confidence.patch_radius
    assert cfg.propagation.iterations == paper.propagation.iterations
    assert cfg.edges.partner_radius == paper.edges.partner_radius
    assert cfg.edges.depth_relative_step == pytest.approx(paper.edges.depth_relative_step)
    # the rig's footprint is within 10 % of the reference footprint the TSDF lengths are read at
    assert cfg.tsdf.voxel_size == pytest.approx(paper.tsdf.voxel_size, rel=0.1)
    assert cfg.tsdf.sdf_trunc == pytest.approx(paper.tsdf.sdf_trunc * cfg.pixel_rule.trunc_factor, rel=0.1)


def test_quick_preset_values_and_paper_untouched():
    cams = dtu_rig(400, 300)
    quick = apply_pixel_rule(resolve("quick"), cams)
    assert quick.pixel_rule.pixel_scale == pytest.approx(0.5)
    assert quick.confidence.error_unit_px == pytest.approx(0.5)
    assert quick.confidence.patch_radius == 1  # side 3 px = 6 reference px, nearest odd side to 3.5 px
    assert quick.propagation.iterations == 5  # t scales: 5 rings of 400x300 = 10 of 800x600
    assert quick.edges.depth_relative_step == pytest.approx(0.02)
    # the Gaussian budget counts training pixels: half of 400x300, and of 800x600 for the same preset
    assert quick.densify.max_gaussians == 60_000
    assert apply_pixel_rule(resolve("quick"), dtu_rig(800, 600)).densify.max_gaussians == 240_000
    assert apply_pixel_rule(override(resolve("quick"), {"densify": {"gaussians_per_pixel": 0.0}}),
                            cams).densify.max_gaussians == DensifyConfig().max_gaussians
    # applying twice changes nothing (the applied scale is recorded)
    assert apply_pixel_rule(quick, cams) == quick
    # paper: the rule is off, every constant as published, whatever the cameras
    paper = resolve("paper")
    assert "pixel_rule" not in PRESETS["paper"] and paper.pixel_rule.rule == "none"
    assert apply_pixel_rule(paper, cams) == paper
    assert paper.densify.gaussians_per_pixel == 0.0 and paper.densify.max_gaussians == 6_000_000
    with pytest.raises(ValueError, match="pixel_rule.rule"):
        apply_pixel_rule(override(paper, {"pixel_rule": {"rule": "pixels"}}), cams)
