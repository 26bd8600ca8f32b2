"""tools/gpu_check.sh --dry-run: the prepared GPU script's every step, on the CPU at smoke-test sizes
(one subprocess; its benchmarks compile float32 kernels of their own)."""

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
    render = summary["bench_render"]["configs"]
    assert {r["variant"] for r in render} == {"auto/snug", "auto/rect"}
    snug, rect = sorted(render, key=lambda r: r["variant"] != "auto/snug")
    assert snug["pairs_blended"] == rect["pairs_blended"] > 0
    assert snug["pairs_visited"] <= rect["pairs_visited"]
    train = summary["bench_train"]["small"]
    assert train["preset"] == "small" and train["iteration_ms"] > 0 and train["gaussians"] > 0
    assert {"render", "render_neighbour", "confidence", "propagation", "edges", "losses", "backward",
            "optimizer"} <= set(train["stages"])


def test_gpu_check_refuses_a_missing_output_folder_argument():
    proc = subprocess.run(["bash", str(ROOT / "tools" / "gpu_check.sh"), "--dry-run"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "output folder" in proc.stderr
