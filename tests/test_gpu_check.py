"""tools/gpu_check.sh --dry-run: the prepared GPU script's every step, on the CPU at smoke-test sizes
(one subprocess; its two benchmarks compile float32 kernels of their own, several minutes of CI)."""

import json
import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_gpu_check_dry_run_writes_every_result(tmp_path):
    out = tmp_path / "out"
    env = dict(os.environ, TMPDIR=str(tmp_path), PYTHONPATH=str(ROOT))
    env.pop("DPGS_ARCH", None)
    proc = subprocess.run(["bash", str(ROOT / "tools" / "gpu_check.sh"), "--dry-run", str(out)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["arch"] == "cpu" and summary["dry_run"] and summary["tests_exit_code"] == 0
    assert "passed" in (out / "tests.log").read_text()
    (render,) = summary["bench_render"]["configs"]
    assert render["variant"] == "auto" and render["tile_cull"] == "box"  # the rows blend's lists on the CPU
    assert 0 < render["pairs_blended"] <= render["pairs_visited"] and render["forward_ms"] > 0
    train = summary["bench_train"]["small"]
    assert train["preset"] == "small" and train["iteration_ms"] > 0 and train["gaussians"] > 0
    assert {"render", "render_neighbour", "confidence", "propagation", "edges", "losses", "backward",
            "optimizer"} <= set(train["stages"])
    kernels = train["kernel_ms"]  # --kernel-times: the rows blend's forward runs twice per iteration
    forward = [entry for name, entry in kernels.items() if name.endswith("row_blend_kernels.<locals>.forward")]
    assert len(forward) == 1 and forward[0]["calls"] == 2 and forward[0]["ms"] > 0
    assert 0 < sum(entry["ms"] for entry in kernels.values()) <= train["kernel_times_iteration_ms"]


def test_gpu_check_refuses_a_missing_output_folder_argument():
    proc = subprocess.run(["bash", str(ROOT / "tools" / "gpu_check.sh"), "--dry-run"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "output folder" in proc.stderr
