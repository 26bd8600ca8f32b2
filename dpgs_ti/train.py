"""The DP-GS training loop.

Each iteration (README "Training loop"):
1. pick a training view r at random and its neighbour s (dpgs_ti.mvs.select_neighbours);
2. under one ti.ad.Tape: render r with all channels into slot 0;
   once L_dp is active, render s without gradients into slot 1 (tape paused), compute the depth
   confidence C = C_geo * C_pho of r against s, its mask C > tau, and the normal-guided propagation
   from that mask; once L_ds is active, detect r's abnormal depth edges and draw the L_ds pairs
   (tape paused, so that the backward sees the same pairs); then add
   L_rgb + 0.5 L_dp + 0.03 L_ds + 0.1 L_normal + 100 L_scale (each from its start iteration, each
   switchable for the ablations); s itself is not supervised in that iteration. The benchmark's
   PGSR-style baseline (LossConfig.use_pgsr_multiview, normally with L_dp off) renders s the same
   way and adds PGSR's L_geo and L_ncc of r against s instead (dpgs_ti.losses.pgsr_multiview);
3. back-propagate, accumulate densification statistics, decay opacities (Binocular3DGS, before the
   step), Adam step, densify/prune on schedule, checkpoint on schedule.
Training runs in the unit-sphere frame given by scene.scale_mat.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field

import numpy as np
import taichi as ti

from dpgs_ti import arch
from dpgs_ti.camera import Camera
from dpgs_ti.config import TrainConfig
from dpgs_ti.densify import accumulate_stats, decay_due, decay_opacity, densify_and_prune, densify_due, \
    init_from_points, stats_due
from dpgs_ti.losses import (MultiViewLosses, NormalPriorLoss, PhotometricLoss, ScaleFlattening,
                            add_depth_propagation_loss, add_edge_smoothing_loss)
from dpgs_ti.mvs import AbnormalEdges, ConfidenceMap, DepthPropagation, ViewPriors, select_neighbours
from dpgs_ti.optim import Adam, active_sh_degree
from dpgs_ti.resolution import apply_pixel_rule
from dpgs_ti.render import Renderer
from fields.gaussians import GaussianStore
from scenes.scene import Scene

REF_SLOT, NEIGHBOUR_SLOT = 0, 1


@contextlib.contextmanager
def tape_paused():
    """Kernels launched inside are not recorded by the active ti.ad.Tape (no gradient through
    them). Unlike ti.ad.no_grad this nests safely around functions that use grad_replaced."""
    runtime = ti.lang.impl.get_runtime()
    tape, runtime.target_tape = runtime.target_tape, None
    try:
        yield
    finally:
        runtime.target_tape = tape


def cameras_extent(cameras: list[Camera]) -> float:
    """3DGS getNerfppNorm radius: 1.1 x the largest distance of a camera centre from their mean."""
    centres = np.stack([c.center for c in cameras])
    return 1.1 * float(np.linalg.norm(centres - centres.mean(axis=0), axis=1).max())


@dataclass
class StepRecord:
    iteration: int
    view: int
    neighbour: int | None
    losses: dict
    gaussians: int
    seconds: float


@dataclass
class History:
    records: list = field(default_factory=list)
    densify_events: list = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"records": [r.__dict__ for r in self.records], "densify_events": self.densify_events}

    @staticmethod
    def from_dict(d: dict) -> "History":
        return History([StepRecord(**r) for r in d.get("records", [])], list(d.get("densify_events", [])))


class Trainer:
    """Holds every field of one run; ``step`` advances one iteration.

    scene: the training views (images at the training resolution, optional masks and normal
    priors); points_world (N, 3) and colors (N, 3) in [0, 1]: the initial point cloud in the
    scene's world frame.
    """

    def __init__(self, scene: Scene, points_world: np.ndarray, colors: np.ndarray, cfg: TrainConfig):
        arch.settings()
        if len(scene.views) < 2:
            raise ValueError(f"scene {scene.source}: DP-GS needs at least 2 views, got {len(scene.views)}")
        self.cameras = scene.unit_cameras()
        # pixel- and voxel-denominated settings for these cameras (rule "none": unchanged)
        cfg = apply_pixel_rule(cfg, self.cameras)
        self.scene, self.cfg = scene, cfg
        self.n_views = len(self.cameras)
        height = max(c.height for c in self.cameras)
        width = max(c.width for c in self.cameras)
        self.extent = cameras_extent(self.cameras)
        self.rng = np.random.default_rng(cfg.seed)

        capacity = max(cfg.gaussians.initial_capacity, 2 * len(points_world))
        self.store = GaussianStore(capacity, sh_degree=cfg.gaussians.sh_degree)
        init_from_points(self.store, scene.to_unit(points_world), colors, cfg.init)
        # buffers sized to the store up front: regrowing them would recompile every kernel
        self.renderer = Renderer(height, width, slots=2, cfg=cfg.raster, capacity=self.store.capacity)
        self.frames = self.renderer.frames
        self.photometric = PhotometricLoss([v.image for v in scene.views], self.frames, cfg.loss)
        self.scale_loss = ScaleFlattening(cfg.loss)
        self.has_priors = all(v.normal_prior is not None for v in scene.views)
        self.priors = ViewPriors.from_views(scene.views) if self.has_priors else None
        needs_priors = cfg.loss.use_normal_prior or cfg.loss.use_dp or cfg.loss.use_ds or cfg.loss.use_pgsr_multiview
        if needs_priors and not self.has_priors:
            missing = [v.name or str(v.index) for v in scene.views if v.normal_prior is None]
            raise ValueError(f"scene {scene.source}: views {', '.join(missing)} have no normal prior, which "
                             f"L_normal, L_dp, L_ds and the PGSR losses need (give --normals or switch those terms "
                             f"off)")
        self.neighbours = select_neighbours(self.cameras, cfg.neighbours)
        self.last_neighbour = {}  # view -> the neighbour its latest step drew (diagnostics shows that pair)
        if self.has_priors:  # also when the losses are switched off: the previews show the masks
            self.confidence = ConfidenceMap(height, width, cfg.confidence)
            self.propagation = DepthPropagation(height, width, cfg.propagation)
            self.edges = AbnormalEdges(self.priors, cfg.edges)
            self.normal_loss = NormalPriorLoss(cfg.loss.geometry.normal_min_alpha)
            self.multiview = MultiViewLosses(height, width, cfg.confidence, cfg.loss.geometry)
        self.optimizer = Adam(cfg.optim, self.extent)
        self.loss = ti.field(arch.settings().real, shape=(), needs_grad=True)
        self.history = History()
        self.iteration = 0  # iterations completed
        self.stage_seconds = self.stage_cpu_seconds = None  # profile_stages

    # -- the schedule ---------------------------------------------------------------------------
    def active_terms(self, iteration: int) -> dict:
        """Which loss terms are on at ``iteration`` (start iterations and ablation switches)."""
        loss = self.cfg.loss
        return {
            "rgb": True,
            "scale": loss.scale_weight > 0 and iteration >= loss.scale_from_iter,
            "normal": loss.use_normal_prior and iteration >= loss.normal_from_iter,
            "dp": loss.use_dp and iteration >= loss.dp_from_iter,
            "ds": loss.use_ds and iteration >= loss.ds_from_iter,
            "geo": loss.use_pgsr_multiview and iteration >= loss.pgsr_from_iter,
            "ncc": loss.use_pgsr_multiview and iteration >= loss.pgsr_from_iter,
        }

    # -- one iteration --------------------------------------------------------------------------
    def profile_stages(self, enabled: bool = True):
        """Record the wall time of each stage of ``step`` in ``self.stage_seconds`` {name: [s, ...]}
        and the process's CPU time (all threads) in ``self.stage_cpu_seconds``, with a device sync
        around every stage (so only for benchmarks: tools/bench_train.py). On the CPU backend, CPU
        over wall time is the number of cores a stage keeps busy."""
        self.stage_seconds = {} if enabled else None
        self.stage_cpu_seconds = {} if enabled else None

    @contextlib.contextmanager
    def _stage(self, name: str):
        if self.stage_seconds is None:
            yield
            return
        ti.sync()
        t0, c0 = time.perf_counter(), time.process_time()
        yield
        ti.sync()
        self.stage_seconds.setdefault(name, []).append(time.perf_counter() - t0)
        self.stage_cpu_seconds.setdefault(name, []).append(time.process_time() - c0)

    def clear_gradients(self):
        """Zero every gradient before an iteration's tape: Taichi's own clearing (the Tape's
        default) for every field tree but the store's, the projections' and the frames'. The
        first two have mostly unused capacity (about 60 bytes of gradient per Gaussian of
        capacity, 2^18 by default), so only their live part is zeroed; the frames' are zeroed by
        a kernel that is faster on the CPU than Taichi's (fields.zeroing)."""
        proj, frames = self.renderer.proj, self.frames
        arch.clear_gradients_except({self.store.tree_id, proj.tree_id, frames.tree_id})
        self.store.clear_gradients()
        proj.clear_gradients(REF_SLOT, self.store.count)
        frames.clear_gradients()

    def _add_losses(self, terms: dict, cam: Camera, view: int) -> dict:
        """Add every active term to self.loss (on the caller's tape); returns each term's value."""
        weights = self.cfg.loss.geometry
        losses = {}

        def added(name, before):
            losses[name] = float(self.loss[None]) - before
            return float(self.loss[None])

        total = 0.0
        self.photometric.add_rgb(self.loss, view)
        total = added("rgb", total)
        if terms["scale"]:
            self.scale_loss.add(self.loss, self.store, self.renderer.proj, REF_SLOT)
            total = added("scale", total)
        if terms["normal"]:
            self.normal_loss.add(self.frames, self.priors, cam, view, self.loss, weights.lambda_normal)
            total = added("normal", total)
        if terms["dp"]:
            add_depth_propagation_loss(self.frames, self.propagation, self.loss, weights.lambda_dp,
                                       min_alpha=weights.dp_min_alpha)
            total = added("dp", total)
        if terms["ds"]:
            add_edge_smoothing_loss(self.frames, self.edges, self.priors, cam, view, self.loss, weights.lambda_ds)
            total = added("ds", total)
        if terms["geo"]:
            self.multiview.add_geo(self.loss, weights.lambda_geo)
            total = added("geo", total)
        if terms["ncc"]:
            self.multiview.add_ncc(self.loss, weights.lambda_ncc)
            added("ncc", total)
        return losses

    def _geometric_targets(self, view: int, neighbour: int, render_neighbour: bool, dp: bool, edges: bool,
                           pair_rng=None):
        """The no-gradient half of the geometric terms, for reference ``view`` rendered into REF_SLOT:
        the neighbour's depth (NEIGHBOUR_SLOT), the confidence map and the propagated depth (L_dp's
        target) when ``dp``, the abnormal edges when ``edges`` and, given ``pair_rng``, L_ds's pairs
        drawn from them. ``step`` and ``diagnostics`` both call it, so that the previews show what
        training computes. The caller pauses the tape."""
        stage = self._stage
        cam, src = self.cameras[view], self.cameras[neighbour]
        if render_neighbour:
            with stage("render_neighbour"):
                # depth only: C_geo reprojects the neighbour's depth, C_pho reads the photos
                self.renderer.render(self.store, src, NEIGHBOUR_SLOT, color=False)
        if dp:
            with stage("confidence"):
                self.confidence.compute(self.frames, self.priors, cam, view, [(src, neighbour, NEIGHBOUR_SLOT)],
                                        ref_slot=REF_SLOT)
            with stage("propagation"):
                self.propagation.run(self.frames, self.confidence.mask, self.priors, cam, view, ref_slot=REF_SLOT)
        if edges:
            with stage("edges"):
                self.edges.detect(self.frames, cam, view, ref_slot=REF_SLOT)
                if pair_rng is not None:
                    self.edges.sample_pairs(self.frames, pair_rng)

    def step(self) -> StepRecord:
        it = self.iteration + 1  # 1-based, as 3DGS counts
        t0 = time.perf_counter()
        cfg = self.cfg
        view = int(self.rng.integers(self.n_views))
        neighbour = self.neighbours[view][int(self.rng.integers(len(self.neighbours[view])))]
        terms = self.active_terms(it)
        cam = self.cameras[view]
        sh_degree = active_sh_degree(it, cfg.optim, self.store.sh_degree)
        src = self.cameras[neighbour]
        uses_neighbour = terms["dp"] or terms["geo"] or terms["ncc"]
        stage = self._stage
        with stage("clear_gradients"):
            self.clear_gradients()
        tape = ti.ad.Tape(self.loss, clear_gradients=False)
        tape.eval_on_exit = False  # the backward runs below, as a stage of its own
        with tape:
            with stage("render"):
                self.renderer.render(self.store, cam, REF_SLOT, sh_degree=sh_degree)
            with tape_paused():
                self._geometric_targets(view, neighbour, uses_neighbour, terms["dp"], terms["ds"], self.rng)
            if terms["geo"] or terms["ncc"]:  # on the tape: its backward carries L_ncc's gradient
                with stage("pgsr_prepare"):
                    self.multiview.prepare(self.frames, self.priors, cam, view, src, neighbour, NEIGHBOUR_SLOT,
                                           ref_slot=REF_SLOT)
            with stage("losses"):
                losses = self._add_losses(terms, cam, view)
        with stage("backward"):
            tape.grad()
        losses["total"] = float(self.loss[None])
        if not math.isfinite(losses["total"]):
            raise FloatingPointError(f"iteration {it}: the loss is {losses['total']} ({losses})")
        losses["psnr"] = self.photometric.psnr(view)

        densify = cfg.densify
        with stage("optimizer"):
            if stats_due(it, densify):
                accumulate_stats(self.store, self.renderer.proj, REF_SLOT, cam.width, cam.height)
            if decay_due(it, densify):
                decay_opacity(self.store, densify.opacity_decay_factor)
            self.optimizer.step(self.store, it)
        if densify_due(it, densify):
            event = densify_and_prune(self.store, densify, self.extent, self.rng, it, self.cameras)
            event["iteration"] = it
            self.history.densify_events.append(event)
            if self.store.count == 0:
                raise RuntimeError(f"iteration {it}: pruning removed every Gaussian ({event})")
        self.iteration = it
        self.last_neighbour[view] = neighbour
        record = StepRecord(it, view, neighbour if uses_neighbour else None, losses, self.store.count,
                            time.perf_counter() - t0)
        self.history.records.append(record)
        return record

    # -- outputs --------------------------------------------------------------------------------
    def render_view(self, view: int, slot: int = REF_SLOT, camera: Camera | None = None) -> dict:
        """Render training view ``view`` (or ``camera``, training frame, at most the training size; no
        gradients) and return the slot's outputs as numpy (colour, alpha, normal, dist, depth in
        unit-sphere units)."""
        self.renderer.render(self.store, self.cameras[view] if camera is None else camera, slot,
                             sh_degree=active_sh_degree(self.iteration, self.cfg.optim, self.store.sh_degree))
        return self.frames.to_numpy(slot)

    def input_psnr(self) -> list:
        """PSNR (dB) of every training view rendered now against its photo."""
        values = []
        for v in range(self.n_views):
            self.render_view(v)
            values.append(self.photometric.psnr(v))
        return values

    def diagnostics(self, view: int) -> dict:
        """Everything the previews show for ``view``: render, depth, normal and, when priors exist,
        the confidence mask, the propagated mask and the abnormal-edge mask (H, W) arrays."""
        out = self.render_view(view, REF_SLOT)
        out = {k: np.array(v) for k, v in out.items()}
        if self.has_priors:
            # the neighbour the last step on this view drew (the first before any)
            neighbour = self.last_neighbour.get(view, self.neighbours[view][0])
            self._geometric_targets(view, neighbour, render_neighbour=True, dp=True, edges=True)
            out["confidence"] = self.confidence.to_numpy()["conf"]
            out["confidence_mask"] = self.confidence.to_numpy()["mask"]
            out["propagated_mask"] = self.propagation.to_numpy()["mask"]
            out["abnormal_edges"] = self.edges.to_numpy()["abnormal"]
        return out

    # -- checkpoints ----------------------------------------------------------------------------
    def state_extra(self) -> dict:
        return {"history": self.history.to_dict(), "iteration": self.iteration}

    def load_state(self, iteration: int, rng, optimizer_state: dict, extra: dict):
        self.iteration = int(iteration)
        if rng is not None:
            self.rng = rng
        self.optimizer.load_state_dict(optimizer_state)
        self.history = History.from_dict(extra.get("history", {}))
