"""Adam kernels against a numpy float64 Adam (torch.optim.Adam's formulas), and the schedules."""

import math

import numpy as np
import pytest

from dpgs_ti.config import OptimConfig
from dpgs_ti.optim import Adam, active_sh_degree, learning_rates, position_lr
from fields.gaussians import GaussianStore

CFG = OptimConfig()
EXTENT = 2.5


def numpy_adam(p, g, m, v, lr, step, cfg):
    """torch.optim.Adam (no weight decay, no amsgrad), written from its documented update."""
    m = cfg.beta1 * m + (1 - cfg.beta1) * g
    v = cfg.beta2 * v + (1 - cfg.beta2) * g * g
    m_hat_scale = lr / (1 - cfg.beta1**step)
    denom = np.sqrt(v) / math.sqrt(1 - cfg.beta2**step) + cfg.eps
    return p - m_hat_scale * m / denom, m, v


def random_params(rng, n, n_sh):
    return {
        "mean": rng.normal(size=(n, 3)),
        "quat": rng.normal(size=(n, 4)),
        "log_scale": rng.normal(size=(n, 3)) - 3,
        "opacity": rng.normal(size=n),
        "sh": rng.normal(size=(n, n_sh, 3)),
    }


def test_position_schedule_values():
    assert position_lr(0, CFG, EXTENT) == pytest.approx(1.6e-4 * EXTENT, rel=1e-12)
    assert position_lr(CFG.position_lr_max_steps, CFG, EXTENT) == pytest.approx(1.6e-6 * EXTENT, rel=1e-12)
    # log-linear: halfway is the geometric mean, 1.6e-5
    assert position_lr(CFG.position_lr_max_steps // 2, CFG, EXTENT) == pytest.approx(1.6e-5 * EXTENT, rel=1e-12)
    quarter = position_lr(CFG.position_lr_max_steps // 4, CFG, EXTENT)
    assert quarter == pytest.approx(EXTENT * 1.6e-4 * 10 ** (-0.5), rel=1e-12)
    # held at the final rate after the schedule
    assert position_lr(3 * CFG.position_lr_max_steps, CFG, EXTENT) == pytest.approx(1.6e-6 * EXTENT, rel=1e-12)


def test_other_learning_rates_and_sh_schedule():
    lrs = learning_rates(123, CFG, EXTENT)
    assert lrs["sh_dc"] == 2.5e-3 and lrs["sh_rest"] == pytest.approx(2.5e-3 / 20)
    assert (lrs["opacity"], lrs["log_scale"], lrs["quat"]) == (0.05, 5e-3, 1e-3)
    assert [active_sh_degree(it, CFG, 3) for it in (0, 999, 1000, 2500, 3000, 9000)] == [0, 0, 1, 2, 3, 3]
    assert active_sh_degree(5000, CFG, 1) == 1


def test_adam_matches_numpy_over_several_steps_including_zero_gradients():
    rng = np.random.default_rng(7)
    store = GaussianStore(capacity=16, sh_degree=1)
    n = 11  # fewer than the capacity: rows past count must stay untouched
    ref = random_params(rng, n, store.n_sh)
    store.set_params(**ref)
    ref_m = {k: np.zeros_like(a) for k, a in ref.items()}
    ref_v = {k: np.zeros_like(a) for k, a in ref.items()}
    adam = Adam(CFG, EXTENT)
    iterations = [1, 2, 3, 500, 501]
    for step, it in enumerate(iterations, start=1):
        zero_step = step == 3  # a step without gradients still moves by the first moment
        grads = {k: (np.zeros_like(a) if zero_step else rng.normal(size=a.shape) * 10.0 ** rng.integers(-6, 0))
                 for k, a in ref.items()}
        for k, g in grads.items():
            full = np.zeros_like(store.params[k].grad.to_numpy())
            full[:n] = g
            store.params[k].grad.from_numpy(full)
        before = store.get_params()
        lrs = adam.step(store, it)
        assert lrs["mean"] == pytest.approx(position_lr(it, CFG, EXTENT))
        for k in ref:
            if k == "sh":
                lr = np.full(ref[k].shape, lrs["sh_rest"])
                lr[:, 0, :] = lrs["sh_dc"]
            else:
                lr = lrs[k]
            ref[k], ref_m[k], ref_v[k] = numpy_adam(ref[k], grads[k], ref_m[k], ref_v[k], lr, step, CFG)
        got = store.get_params()
        for k in ref:
            np.testing.assert_allclose(got[k], ref[k], rtol=1e-12, atol=1e-14, err_msg=f"{k} step {step}")
            np.testing.assert_allclose(store.exp_avg[k].to_numpy()[:n], ref_m[k], rtol=1e-12, atol=1e-300)
            np.testing.assert_allclose(store.exp_avg_sq[k].to_numpy()[:n], ref_v[k], rtol=1e-12, atol=1e-300)
            if zero_step:  # the zero-gradient step really moved every parameter
                assert np.all(got[k] != before[k])
    assert adam.step_count == len(iterations)
    tail = store.params["mean"].to_numpy()[n:]
    assert np.all(tail == 0)


def test_state_dict_round_trip_and_bad_extent():
    adam = Adam(CFG, 1.5)
    adam.step_count = 42
    other = Adam(CFG, 9.0)
    other.load_state_dict(adam.state_dict())
    assert (other.step_count, other.extent) == (42, 1.5)
    with pytest.raises(ValueError, match="extent"):
        Adam(CFG, 0.0)


# ---- presets and the iteration scaling of every schedule (config/) ------------------------------
def _walk(cfg, prefix=""):
    from dataclasses import fields, is_dataclass

    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            yield from _walk(value, prefix + f.name + ".")
        else:
            yield prefix + f.name, f, value


def test_every_schedule_setting_is_declared_iteration_valued():
    """An integer setting named like a schedule must be declared with iteration_valued(...); a count
    that is not a training schedule (e.g. propagation iterations) opts out explicitly with
    field(default=..., metadata={"scale": None})."""
    from dpgs_ti.config import TrainConfig

    words = ("iter", "interval", "steps")
    checked = 0
    for name, f, value in _walk(TrainConfig()):
        if isinstance(value, int) and not isinstance(value, bool) and any(w in name.split(".")[-1] for w in words):
            assert "scale" in f.metadata, f"{name} looks like a schedule but is not declared iteration_valued"
            checked += 1
    assert checked >= 10


# what the short-run policy (config.SHORT_RUN) sets beyond the scaled schedules
SHORT_RUN_KEYS = {"densify.until_iter", "densify.opacity_decay_until_iter", "optim.position_lr_init",
                  "optim.position_lr_final", "loss.geometry.dp_min_alpha", "loss.geometry.pgsr_min_alpha",
                  "densify.prune_unseen", "densify.gaussians_per_pixel", "pixel_rule.rule"}


def test_quick_preset_is_the_paper_schedule_scaled_by_one_fifth():
    from dpgs_ti.config import resolve

    paper, quick = resolve("paper"), resolve("quick")
    assert (paper.iterations, paper.resolution, quick.iterations, quick.resolution) == (10000, (800, 600), 2000,
                                                                                          (400, 300))
    scaled = 0
    for (name, f, p), (_, _, q) in zip(_walk(paper), _walk(quick)):
        kind = f.metadata.get("scale")
        if name in SHORT_RUN_KEYS:
            continue
        if kind == "iterations":
            assert q == max(round(p / 5), 1 if p > 0 else 0), name
            scaled += 1
        elif name != "resolution":
            assert q == p, name
    assert scaled >= 12
    assert (quick.densify.from_iter, quick.densify.interval) == (100, 20)
    assert (quick.optim.position_lr_max_steps, quick.loss.dp_from_iter, quick.densify.opacity_decay_factor) == (
        2000, 460, 0.995)  # the decay factor is a rate, kept as published


def test_short_run_policy_of_the_reduced_presets():
    """quick and small: densification and opacity decay end at half the run, the position lr keeps
    the 10K schedule's total travel, the resolution rule, the named deviations and the Gaussian budget are on."""
    from dpgs_ti.config import resolve

    paper = resolve("paper")
    travel = lambda c: sum(c.optim.position_lr_init * (c.optim.position_lr_final / c.optim.position_lr_init) ** (
        k / c.optim.position_lr_max_steps) for k in range(c.iterations))  # noqa: E731 (log-linear decay)
    for name, n in (("quick", 2000), ("small", 1000)):
        cfg = resolve(name)
        assert (cfg.densify.until_iter, cfg.densify.opacity_decay_until_iter) == (n // 2, n // 2)
        assert travel(cfg) == pytest.approx(travel(paper), rel=5e-3)  # sums of n vs 10000 steps
        assert cfg.pixel_rule.rule == "focal" and cfg.densify.prune_unseen and cfg.densify.gaussians_per_pixel == 0.5
        assert cfg.loss.geometry.dp_min_alpha == cfg.loss.geometry.pgsr_min_alpha == 0.5
    assert paper.pixel_rule.rule == "none" and not paper.densify.prune_unseen and paper.densify.gaussians_per_pixel == 0
    assert (paper.densify.until_iter, paper.densify.opacity_decay_until_iter) == (10000, 10000)


def test_paper_preset_values_and_overrides():
    from dpgs_ti.config import TrainConfig, resolve

    paper = resolve("paper")
    assert paper == TrainConfig()
    assert (paper.loss.geometry.lambda_dp, paper.loss.geometry.lambda_ds, paper.loss.geometry.lambda_normal) == (
        0.5, 0.03, 0.1)
    assert (paper.loss.scale_weight, paper.densify.opacity_decay_factor, paper.densify.from_iter) == (100.0, 0.995,
                                                                                                      500)
    # a new iteration count rescales the schedules; explicit values in the same mapping win
    custom = resolve("paper", {"iterations": 1000, "densify": {"interval": 7}, "loss": {"use_dp": False}})
    assert (custom.densify.interval, custom.densify.from_iter, custom.loss.use_dp) == (7, 50, False)
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        resolve("fast")
    with pytest.raises(ValueError, match="no setting 'intervall'"):
        resolve("quick", {"densify": {"intervall": 3}})
