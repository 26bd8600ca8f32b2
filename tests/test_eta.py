"""The training bar's ETA (dpgs_ti/eta.py): exact on iteration times that follow its own model, a
lower bound only where nothing bounds the Gaussian count, deaf to compiling iterations, and shown
by the bar in place of tqdm's own estimate."""

import io

import numpy as np
import pytest

from dpgs_ti import eta
from dpgs_ti.config import resolve
from dpgs_ti.eta import EtaForecast, EtaSchedule
from dpgs_ti.resolution import apply_pixel_rule
from scenes.synthetic.rig import dtu_cameras

BUDGETED = EtaSchedule(iterations=2000, pixels=400 * 300, densify_from=100, densify_until=1000, budget=60_000,
                       geometric_from=460)


def model_seconds(iteration, gaussians, t0, schedule):
    """The module docstring's t(i), written out once more for one iteration."""
    half_cost = eta.GAUSSIANS_PER_PIXEL_AT_HALF_COST * schedule.pixels
    geometric = schedule.geometric_from is not None and iteration >= schedule.geometric_from
    return t0 * (1.0 + gaussians / half_cost) * (eta.GEOMETRIC_COST_FACTOR if geometric else 1.0)


def forecast_count(iteration, now, gaussians, schedule):
    """The count forecast after ``now``: linear from ``gaussians`` (from densify_from on) to the
    budget at a third of the densification window."""
    start = max(now, schedule.densify_from)
    reached = max(start + 1, schedule.densify_from + (schedule.densify_until - schedule.densify_from) / 3)
    return gaussians + (schedule.budget - gaussians) * min(max((iteration - start) / (reached - start), 0.0), 1.0)


@pytest.mark.parametrize("now", [50, 300, 700, 1500])
def test_the_forecast_is_exact_when_the_iterations_follow_its_model(now):
    """Iterations timed by the model with one t_0 (the count constant over the window): the forecast
    is the sum of the model over the rest of the run, counted here one iteration at a time."""
    t0, gaussians = 0.1, 20_000 if now < 1000 else 59_000
    forecast = EtaForecast(BUDGETED)
    for i in range(now - eta.WINDOW + 1, now + 1):
        forecast.add(i, model_seconds(i, gaussians, t0, BUDGETED), gaussians)
    counts = [forecast_count(i, now, gaussians, BUDGETED) if now < BUDGETED.densify_until else gaussians
              for i in range(now + 1, BUDGETED.iterations + 1)]
    expected = sum(model_seconds(i, g, t0, BUDGETED) for i, g in zip(range(now + 1, BUDGETED.iterations + 1), counts))
    assert forecast.remaining_s() == pytest.approx(expected, rel=1e-9)
    assert not forecast.lower_bound
    # tqdm's estimate (the latest iterations' rate) is far below it while the count and the terms are to grow
    naive = model_seconds(now, gaussians, t0, BUDGETED) * (BUDGETED.iterations - now)
    assert (expected / naive > 2.0) == (now < 460)


def test_the_count_is_held_where_nothing_bounds_it_and_the_eta_says_so():
    unbudgeted = EtaSchedule(iterations=10_000, pixels=800 * 600, densify_from=500, densify_until=5000, budget=None,
                             geometric_from=None)
    forecast = EtaForecast(unbudgeted)
    assert forecast.text() == "?" and forecast.remaining_s() is None
    forecast.add(600, 0.5, 100_000)
    held = 0.5 * (10_000 - 600)  # the same cost for every later iteration
    assert forecast.remaining_s() == pytest.approx(held, rel=1e-12)
    assert forecast.lower_bound and forecast.text() == ">=1:18:20"  # 4700 s
    assert "lower bound" in unbudgeted.describe(600)
    forecast.add(5000, 0.5, 100_000)
    assert not forecast.lower_bound and not forecast.text().startswith(">=")


def test_compiling_iterations_and_single_slow_ones_do_not_move_the_forecast():
    forecast = EtaForecast(BUDGETED)
    for i in range(1200, 1240):
        forecast.add(i, 0.3, 59_000)
    before = forecast.remaining_s()
    forecast.add(1240, 60.0, 59_000, compiling=True)  # a term's first use
    assert forecast.remaining_s() == pytest.approx(before * (2000 - 1240) / (2000 - 1239), rel=1e-12)
    forecast.add(1241, 5.0, 59_000)  # a densification step or a recompilation after the store grew
    assert forecast.remaining_s() == pytest.approx(before * (2000 - 1241) / (2000 - 1239), rel=1e-12)


def test_the_schedule_of_the_presets():
    """quick at 400x300: the budget (half the pixels) and L_dp's start; paper: no budget."""
    cams = [c.transformed(131.38, np.zeros(3)) for c in dtu_cameras(np.zeros(3), 400, 300, np.random.default_rng(0))]
    quick = apply_pixel_rule(resolve("quick"), cams)
    schedule = EtaSchedule.of(quick, cams)
    assert (schedule.iterations, schedule.pixels, schedule.budget) == (quick.iterations, 120_000, 60_000)
    assert (schedule.densify_from, schedule.densify_until) == (quick.densify.from_iter, quick.densify.until_iter)
    assert schedule.geometric_from == quick.loss.dp_from_iter
    assert "budget of 60000" in schedule.describe(1) and f"from iteration {quick.loss.dp_from_iter}" in \
        schedule.describe(1)
    paper = apply_pixel_rule(resolve("paper"), cams)
    assert EtaSchedule.of(paper, cams).budget is None


def test_the_bar_shows_the_forecast():
    from dpgs_ti.pipeline import _ForecastBar

    out = io.StringIO()
    bar = _ForecastBar(total=10, file=out, bar_format=_ForecastBar.BAR_FORMAT, mininterval=0)
    bar.eta = ">=1:23"
    bar.update(1)
    bar.close()
    assert "<>=1:23," in out.getvalue()
