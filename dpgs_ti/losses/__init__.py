"""The training losses, each adding its weighted term to a 0-D loss field inside ``ti.ad.Tape``:
the colour loss L_rgb (photometric), PGSR's scale flattening (scale_flattening), DP-GS's geometric
losses L_dp, L_ds, L_normal on the multi-view stages of dpgs_ti.mvs (geometric), and PGSR's L_geo
and L_ncc, the benchmark's baseline (pgsr_multiview)."""

from dpgs_ti.losses.geometric import NormalPriorLoss, add_depth_propagation_loss, add_edge_smoothing_loss
from dpgs_ti.losses.pgsr_multiview import MultiViewLosses
from dpgs_ti.losses.photometric import PhotometricLoss
from dpgs_ti.losses.scale_flattening import ScaleFlattening

__all__ = ["MultiViewLosses", "NormalPriorLoss", "PhotometricLoss", "ScaleFlattening", "add_depth_propagation_loss",
           "add_edge_smoothing_loss"]
