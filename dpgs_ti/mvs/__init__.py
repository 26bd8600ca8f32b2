"""Multi-view geometry stages of DP-GS: depth confidence, normal-guided propagation and abnormal
depth edges (the losses built on them are in dpgs_ti.losses); PatchMatch stereo and fusion for a
dense initialisation and a normal prior (dpgs_ti.mvs.patchmatch, dpgs_ti.mvs.fusion)."""

from dpgs_ti.mvs.confidence import ConfidenceMap
from dpgs_ti.mvs.edges import AbnormalEdges
from dpgs_ti.mvs.neighbours import select_neighbours
from dpgs_ti.mvs.propagation import DepthPropagation
from dpgs_ti.mvs.view_priors import ViewPriors

__all__ = ["AbnormalEdges", "ConfidenceMap", "DepthPropagation", "ViewPriors", "select_neighbours"]
