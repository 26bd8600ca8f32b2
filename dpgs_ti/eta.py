"""The training bar's ETA: the remaining wall time forecast from this run's own iteration times and
a cost model of what the schedule changes later.

tqdm's own ETA assumes that the remaining iterations run as fast as the latest ones. They do not:
while densification runs the Gaussian count grows several-fold (under the reduced presets' budget
it reaches the budget early), and L_dp's stages (the neighbour's render, the confidence map, the
propagation) join at ``dp_from_iter``. The first estimate of the quick demo run was 3:16 for 11:19
of training (docs/benchmark/first_run/README.md).

The model, for iteration i with G(i) Gaussians on W x H training pixels::

    t(i) = t_0 * (1 + G(i) / (GAUSSIANS_PER_PIXEL_AT_HALF_COST * W * H)) * m(i)

- t_0, the iteration's cost without Gaussians (per-pixel work), is re-estimated at every update
  from the latest WINDOW iterations: the median of t / (the bracket x m) over them (a median: the
  densification steps and the recompilations after the store grows are single slow iterations).
- m(i) is GEOMETRIC_COST_FACTOR from the first iteration of a term that renders the neighbour view
  (L_dp, or PGSR's L_geo/L_ncc), else 1.
- G(i) is the current count once densification has ended, and while it runs without a budget (the
  paper preset): then nothing bounds the growth and the ETA is a lower bound until it ends. Under a
  budget the count grows linearly from the current one to the budget, which it reaches
  BUDGET_REACHED_AT of the way through the densification window (or now, where that is past).

The constants were chosen on the quiet quick runs of docs/benchmark/first_run (the built-in demo
and smooth_curves, 400x300 training, budget 60 000): fitting t = a + b*G to the iterations before
L_dp gave a/b = 43 000 and 37 000 Gaussians (0.36 and 0.31 per pixel); the iterations with L_dp took
1.48x and 1.32x that fit; the count reached 95 % of the budget at iterations 340 and 420 of the
window 100-1000 (0.27 and 0.36 of it). tools/bench_eta.py replays recorded runs through this class
and prints the forecast against the time the run then took.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GAUSSIANS_PER_PIXEL_AT_HALF_COST = 0.33  # G / (W*H) at which the Gaussians cost as much as the pixels
GEOMETRIC_COST_FACTOR = 1.4  # an iteration with the neighbour view's stages / one without
BUDGET_REACHED_AT = 1 / 3  # fraction of the densification window after which the count is at the budget
WINDOW = 50  # iterations the per-pixel cost t_0 is estimated from


@dataclass(frozen=True)
class EtaSchedule:
    """What the forecast needs to know of a run: iterations are 1-based, as Trainer counts them."""

    iterations: int  # the last iteration
    pixels: int  # W x H of the training frame
    densify_from: int
    densify_until: int
    budget: int | None  # the Gaussian budget; None: no budget bounds the count (the forecast holds it)
    geometric_from: int | None  # first iteration that renders the neighbour view; None: never

    @classmethod
    def of(cls, cfg, cameras) -> "EtaSchedule":
        """The schedule of TrainConfig ``cfg`` (the pixel rule applied, as Trainer.cfg) on ``cameras``."""
        loss, densify = cfg.loss, cfg.densify
        starts = [s for on, s in ((loss.use_dp, loss.dp_from_iter), (loss.use_pgsr_multiview, loss.pgsr_from_iter))
                  if on]
        pixels = int(np.median([c.width * c.height for c in cameras]))
        return cls(cfg.iterations, pixels, densify.from_iter, densify.until_iter,
                   densify.max_gaussians if densify.gaussians_per_pixel > 0 else None, min(starts, default=None))

    def bounded(self, now: int) -> bool:
        """Whether the forecast of the count is bounded after iteration ``now`` (a budget, or
        densification over); if not, the ETA is a lower bound."""
        return self.budget is not None or now >= self.densify_until

    @property
    def budget_reached(self) -> float:
        """The iteration by which the forecast count reaches the budget."""
        return self.densify_from + BUDGET_REACHED_AT * (self.densify_until - self.densify_from)

    def describe(self, now: int) -> str:
        """One line for the log: what the ETA forecasts after iteration ``now``."""
        if not self.bounded(now):
            return (f"the bar's ETA is a lower bound until densification ends at iteration {self.densify_until}: "
                    f"each densification adds Gaussians, no budget bounds them, and the iterations slow down")
        changes = []
        if self.budget is not None and now < self.densify_until:
            changes.append(f"the Gaussian count growing to the budget of {self.budget} by iteration "
                           f"{max(now, round(self.budget_reached))}")
        if self.geometric_from is not None and now < self.geometric_from:
            changes.append(f"iterations {GEOMETRIC_COST_FACTOR}x slower from iteration {self.geometric_from} on "
                           f"(the neighbour view's stages)")
        return (f"the bar's ETA forecasts {' and '.join(changes) or 'the iterations as fast as the latest ones'} "
                f"(dpgs_ti/eta.py)")


class EtaForecast:
    """Feed it every finished iteration (``add``); ``remaining_s`` forecasts the rest."""

    def __init__(self, schedule: EtaSchedule):
        self.schedule = schedule
        self._samples: list[tuple[int, float, int]] = []  # (iteration, seconds, Gaussians), latest WINDOW
        self.now, self.gaussians = 0, 0  # the latest iteration added and its count

    def add(self, iteration: int, seconds: float, gaussians: int, compiling: bool = False):
        """One finished iteration; ``compiling``: it compiled kernels (a term's first use), so its time
        says nothing about the others."""
        self.now, self.gaussians = iteration, gaussians
        if not compiling:
            self._samples = [*self._samples[-(WINDOW - 1):], (iteration, seconds, gaussians)]

    def _factor(self, iterations: np.ndarray, gaussians: np.ndarray) -> np.ndarray:
        s = self.schedule
        geometric = np.zeros(len(iterations), bool) if s.geometric_from is None else iterations >= s.geometric_from
        return (1.0 + gaussians / (GAUSSIANS_PER_PIXEL_AT_HALF_COST * s.pixels)) * np.where(
            geometric, GEOMETRIC_COST_FACTOR, 1.0)

    def counts(self, iterations: np.ndarray, now: int, gaussians: int) -> np.ndarray:
        """The forecast Gaussian count at ``iterations`` (after ``now``, when the count is ``gaussians``)."""
        s = self.schedule
        if s.budget is None or now >= s.densify_until:
            return np.full(len(iterations), float(gaussians))
        start = max(now, s.densify_from)
        reached = max(start + 1.0, s.budget_reached)
        grown = np.clip((iterations - start) / (reached - start), 0.0, 1.0)
        return gaussians + (max(gaussians, s.budget) - gaussians) * grown

    @property
    def lower_bound(self) -> bool:
        """True while the forecast cannot bound the count's growth (densification without a budget)."""
        return not self.schedule.bounded(self.now)

    def remaining_s(self) -> float | None:
        """Seconds forecast for the iterations after the latest one added; None before any."""
        if not self._samples:
            return None
        done = np.array(self._samples, dtype=np.float64)
        t0 = float(np.median(done[:, 1] / self._factor(done[:, 0], done[:, 2])))
        later = np.arange(self.now + 1, self.schedule.iterations + 1, dtype=np.float64)
        return t0 * float(self._factor(later, self.counts(later, self.now, self.gaussians)).sum())

    def text(self) -> str:
        """The bar's field: 'm:ss' or 'h:mm:ss', '>=' before it while it is a lower bound, '?' before any."""
        left = self.remaining_s()
        if left is None:
            return "?"
        minutes, seconds = divmod(int(round(left)), 60)
        hours, minutes = divmod(minutes, 60)
        clock = f"{hours}:{minutes:02d}:{seconds:02d}" if hours else f"{minutes}:{seconds:02d}"
        return (">=" if self.lower_bound else "") + clock
