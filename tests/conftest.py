"""Test session setup: Taichi on the CPU in float64 (DPGS_TEST_ARCH overrides the backend)."""

import os

from dpgs_ti import arch


def pytest_configure(config):
    arch.init(arch=os.environ.get("DPGS_TEST_ARCH", "cpu"), dtype="f64")


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def renderer():
    """One renderer for the whole session (new field objects would recompile every kernel)."""
    from dpgs_ti.render import Renderer

    return Renderer(48, 64)


@pytest.fixture(scope="session")
def store():
    """One Gaussian store (SH degree 3) shared by the renderer tests; each test sets its Gaussians."""
    from fields.gaussians import GaussianStore

    return GaussianStore(64, sh_degree=3)


@pytest.fixture(scope="session")
def tiny_scene_folder(tmp_path_factory):
    """The textured_object scene at 64x48 (seed 0), generated once per session (generation costs about
    a minute on 2 loaded cores); a test that changes it works on a copy."""
    from scenes.synthetic import make_scene

    return make_scene("textured_object", tmp_path_factory.mktemp("tiny_scene"), width=64, height=48, seed=0)
