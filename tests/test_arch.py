"""arch=auto on a machine without CUDA: a quiet probe and one line saying what runs."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dpgs_ti.arch import cuda_driver_present

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(cuda_driver_present(), reason="this machine has a CUDA driver: auto may start CUDA")
def test_auto_without_cuda_starts_the_cpu_quietly_and_says_why():
    code = "from dpgs_ti import arch; print(arch.init(arch='auto').describe())"
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false", PYTHONPATH=str(ROOT))
    env.pop("DPGS_ARCH", None)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # no "libcuda.so lib not found", no "falling back to CPU"
    lines = done.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("Taichi ") and " on cpu (arch=auto: no CUDA driver" in lines[0]
