"""arch=auto on a machine without CUDA: a quiet probe and one line saying what runs."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dpgs_ti.arch import cuda_driver_present

ROOT = Path(__file__).resolve().parents[1]


def run_python(code: str, **env_vars) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter on this checkout, without the caller's DPGS_ARCH / DPGS_DTYPE."""
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false", PYTHONPATH=str(ROOT))
    env.pop("DPGS_ARCH", None)
    env.pop("DPGS_DTYPE", None)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env={**env, **env_vars},
                          timeout=120)
    assert done.returncode == 0, done.stderr
    return done


@pytest.mark.skipif(cuda_driver_present(), reason="this machine has a CUDA driver: auto may start CUDA")
def test_auto_without_cuda_starts_the_cpu_quietly_and_says_why():
    done = run_python("from dpgs_ti import arch; print(arch.init(arch='auto').describe())")
    assert done.stderr == ""  # no "libcuda.so lib not found", no "falling back to CPU"
    lines = done.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("Taichi ") and " on cpu (arch=auto: no CUDA driver" in lines[0]


def test_a_start_without_init_warns_and_names_the_defaults():
    """arch.settings() before arch.init(): Taichi starts with the defaults, and says so (never silently)."""
    code = ("import warnings; from dpgs_ti import arch\n"
            "with warnings.catch_warnings(record=True) as caught:\n"
            "    warnings.simplefilter('always'); first = arch.settings(); again = arch.settings()\n"
            "print(len(caught), first.dtype, again is first); print(caught[0].message)")
    done = run_python(code, DPGS_ARCH="cpu")
    counts, message = done.stdout.splitlines()[:2]
    assert counts == "1 f32 True"  # one warning, at the hidden start only
    assert "arch.init() was not called" in message and "on cpu" in message


def test_the_kernel_cache_is_written_even_when_python_skips_destructors(tmp_path):
    """A kernel compiled after arch.init() reaches the offline cache at exit, also when the
    interpreter ends without destroying Taichi's program (os._exit after the exit handlers, as a
    default run_scene run ended: its cache folder stayed empty and every run compiled again)."""
    code = ("import atexit, os, taichi as ti\n"
            "from dpgs_ti import arch\n"
            "arch.init(arch='cpu')\n"
            "@ti.kernel\n"
            "def three() -> ti.i32:\n"
            "    return 3\n"
            "print(three())\n"
            "atexit._run_exitfuncs()\n"
            "os._exit(0)\n")
    script = tmp_path / "kernel.py"  # Taichi reads a kernel's source from its file
    script.write_text(code)
    cache = tmp_path / "cache"
    cache.mkdir()
    env = dict(os.environ, ENABLE_TAICHI_HEADER_PRINT="false", PYTHONPATH=str(ROOT),
               TI_OFFLINE_CACHE_FILE_PATH=str(cache))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "3", done.stderr
    assert any(p.suffix == ".tic" for p in cache.iterdir()), sorted(p.name for p in cache.iterdir())
