"""The benchmark report's bar charts (matplotlib, Agg): a scene's overall Chamfer distance per method.
Its error maps (the full method's best and worst scene) are dpgs_ti.error_map's, the figure of every
run's own report."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def chamfer_bars(results, scene: str, path: Path):
    """Overall CD of every method with runs on ``scene``: bar = mean over seeds, error bar = sample
    std, dots = the seeds. Nothing is written when the scene has no finished run."""
    methods = [m for m in results.plan.methods if not m.same_as]
    values = {m.name: [results.value(scene, m.name, s, "overall") for s in results.plan.seeds] for m in methods}
    values = {k: [v for v in vs if v is not None and np.isfinite(v)] for k, vs in values.items()}
    values = {k: vs for k, vs in values.items() if vs}
    if not values:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.0 + 0.8 * len(values), 3.6))
    x = np.arange(len(values))
    means = [np.mean(vs) for vs in values.values()]
    stds = [np.std(vs, ddof=1) if len(vs) > 1 else 0.0 for vs in values.values()]
    ax.bar(x, means, yerr=stds, capsize=4, color="#7aa6c2", edgecolor="#2b5d7d")
    for i, vs in enumerate(values.values()):
        ax.scatter(np.full(len(vs), i), vs, color="k", s=10, zorder=3)
    ax.set_xticks(x, list(values), rotation=45, ha="right")
    ax.set_ylabel("overall Chamfer distance (mm)")
    ax.set_title(f"{scene}: mean ± std over seeds (dots: seeds)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
