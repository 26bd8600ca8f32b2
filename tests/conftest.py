"""Test session setup: Taichi on the CPU in float64 (DPGS_TEST_ARCH overrides the backend)."""

import os

from dpgs_ti import arch


def pytest_configure(config):
    arch.init(arch=os.environ.get("DPGS_TEST_ARCH", "cpu"), dtype="f64")
