"""Multi-view geometry stages of DP-GS: depth confidence, normal-guided propagation, abnormal
depth edges, and the losses L_dp, L_ds, L_normal built on them; PGSR's L_geo and L_ncc (the
benchmark's baseline); PatchMatch stereo and fusion for a dense initialisation and a normal prior
(dpgs_ti.mvs.patchmatch, dpgs_ti.mvs.fusion)."""

from dpgs_ti.mvs.confidence import ConfidenceMap
from dpgs_ti.mvs.edges import AbnormalEdges
from dpgs_ti.mvs.losses import NormalPriorLoss, add_depth_propagation_loss, add_edge_smoothing_loss
from dpgs_ti.mvs.multiview_losses import MultiViewLosses
from dpgs_ti.mvs.neighbours import select_neighbours
from dpgs_ti.mvs.priors import ViewPriors
from dpgs_ti.mvs.propagation import DepthPropagation

__all__ = ["AbnormalEdges", "ConfidenceMap", "DepthPropagation", "MultiViewLosses", "NormalPriorLoss", "ViewPriors",
           "add_depth_propagation_loss", "add_edge_smoothing_loss", "select_neighbours"]
