"""Adam over the Gaussian store, and the learning-rate and SH-degree schedules.

The update is torch.optim.Adam's (as 3DGS/PGSR use it), applied to every live Gaussian on every
step, whatever its gradient: a Gaussian with zero gradient still moves by its first moment, and
both moments decay. The bias correction counts the optimizer's own steps (one counter for the
whole store; Gaussians added by densification start with zero moments but share the counter, as
torch keeps a parameter's ``step`` when rows are appended to it).

Learning rates per attribute ([method §2.8]): position log-linear from 1.6e-4 to 1.6e-6 (times the
cameras' extent), SH DC 2.5e-3, SH rest 2.5e-3 / 20, opacity logit 0.05, log scale 5e-3,
quaternion 1e-3.
"""

import math

import taichi as ti

from dpgs_ti.config import OptimConfig


def position_lr(iteration: int, cfg: OptimConfig, extent: float) -> float:
    """Learning rate of the Gaussian centres at ``iteration`` (scene units per unit step): the
    log-linear interpolation from ``position_lr_init`` to ``position_lr_final`` over
    ``position_lr_max_steps``, held at the final value afterwards, times ``extent``."""
    t = min(max(iteration / cfg.position_lr_max_steps, 0.0), 1.0)
    log_lr = (1.0 - t) * math.log(cfg.position_lr_init) + t * math.log(cfg.position_lr_final)
    return extent * math.exp(log_lr)


def learning_rates(iteration: int, cfg: OptimConfig, extent: float) -> dict:
    """Learning rate of every optimised quantity at ``iteration``; keys mean, quat, log_scale,
    opacity, sh_dc, sh_rest."""
    return {
        "mean": position_lr(iteration, cfg, extent),
        "quat": cfg.rotation_lr,
        "log_scale": cfg.scaling_lr,
        "opacity": cfg.opacity_lr,
        "sh_dc": cfg.feature_lr,
        "sh_rest": cfg.feature_lr / cfg.feature_rest_divisor,
    }


def active_sh_degree(iteration: int, cfg: OptimConfig, max_degree: int) -> int:
    """SH degree used for rendering at ``iteration``: one more band every ``sh_degree_interval``
    iterations (3DGS oneupSHdegree), up to ``max_degree``."""
    return min(max_degree, iteration // cfg.sh_degree_interval)


@ti.func
def _adam_math(p, g, m, v, step_size, bias2_sqrt, beta1, beta2, eps):
    """torch Adam for one element (scalar, vector or matrix; step_size elementwise)."""
    m_new = beta1 * m + (1.0 - beta1) * g
    v_new = beta2 * v + (1.0 - beta2) * g * g
    p_new = p - step_size * m_new / (ti.sqrt(v_new) / bias2_sqrt + eps)
    return p_new, m_new, v_new


@ti.kernel
def _adam_update(
    p: ti.template(), m: ti.template(), v: ti.template(), n: ti.i32,
    step_size: float, bias2_sqrt: float, beta1: float, beta2: float, eps: float,
):
    for i in range(n):
        p[i], m[i], v[i] = _adam_math(p[i], p.grad[i], m[i], v[i], step_size, bias2_sqrt, beta1, beta2, eps)


@ti.kernel
def _adam_update_sh(
    p: ti.template(), m: ti.template(), v: ti.template(), n: ti.i32,
    step_size_dc: float, step_size_rest: float, bias2_sqrt: float, beta1: float, beta2: float, eps: float,
):
    for i in range(n):
        for k in ti.static(range(p.n)):  # SH coefficient rows: row 0 is the DC term
            step_size = step_size_dc if k == 0 else step_size_rest
            for c in ti.static(range(3)):
                p[i][k, c], m[i][k, c], v[i][k, c] = _adam_math(
                    p[i][k, c], p.grad[i][k, c], m[i][k, c], v[i][k, c], step_size, bias2_sqrt, beta1, beta2, eps
                )


class Adam:
    """Adam over a GaussianStore's parameters (reads ``.grad``, updates params and moments).

    ``extent`` is the cameras' extent in training units (3DGS spatial_lr_scale). ``step(store,
    iteration)`` uses the learning rates of ``iteration`` (the position schedule) and advances the
    step counter used for the bias correction.
    """

    def __init__(self, cfg: OptimConfig, extent: float):
        if not extent > 0:
            raise ValueError(f"the cameras' extent must be positive, got {extent}")
        self.cfg = cfg
        self.extent = float(extent)
        self.step_count = 0

    def step(self, store, iteration: int) -> dict:
        """One Adam step on the ``store.count`` live Gaussians; returns the learning rates used."""
        cfg = self.cfg
        self.step_count += 1
        bias1 = 1.0 - cfg.beta1**self.step_count
        bias2_sqrt = math.sqrt(1.0 - cfg.beta2**self.step_count)
        lrs = learning_rates(iteration, cfg, self.extent)
        common = (bias2_sqrt, cfg.beta1, cfg.beta2, cfg.eps)
        for name in ("mean", "quat", "log_scale", "opacity"):
            _adam_update(
                store.params[name], store.exp_avg[name], store.exp_avg_sq[name], store.count,
                lrs[name] / bias1, *common,
            )
        _adam_update_sh(
            store.params["sh"], store.exp_avg["sh"], store.exp_avg_sq["sh"], store.count,
            lrs["sh_dc"] / bias1, lrs["sh_rest"] / bias1, *common,
        )
        return lrs

    def state_dict(self) -> dict:
        return {"step_count": self.step_count, "extent": self.extent}

    def load_state_dict(self, state: dict):
        self.step_count = int(state["step_count"])
        self.extent = float(state["extent"])
