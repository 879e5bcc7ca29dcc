import os

import numpy as np
import pytest

from twin.gl_env import set_default_gl_backend
from twin.simulator.render.variant import llvm_safe

set_default_gl_backend()  # before any test imports mujoco (the rigtwin program does the same)
llvm_safe()  # DRJIT_LIBLLVM_PATH before any test module imports mitsuba (tests/test_btf_truth.py)


@pytest.fixture(autouse=True, scope="session")
def _arrival_cache_dir(tmp_path_factory):
    """The planner's on-disk arrival cache (twin.planner.arrival_cache) in a folder of this test session,
    not the user's ~/.cache: every run starts cold."""
    old = os.environ.get("RIGTWIN_CACHE")
    os.environ["RIGTWIN_CACHE"] = str(tmp_path_factory.mktemp("rigtwin_cache"))
    yield
    if old is None:
        os.environ.pop("RIGTWIN_CACHE", None)
    else:
        os.environ["RIGTWIN_CACHE"] = old


@pytest.fixture
def rng():
    """The one seeded generator of a test (STYLE: never a default-argument generator)."""
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def rig():
    from twin.planner.rig import load_rig

    return load_rig()


@pytest.fixture(scope="session")
def jit_mi():
    """``mitsuba`` set to the JIT variant the renders use, its plugins registered; skips where
    there is none (the btf kernel needs a JIT variant: no CUDA, no libLLVM >= 16)."""
    import warnings

    from twin.simulator import render as R

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        v = R.choose_variant()
    if v.startswith("scalar"):
        pytest.skip("the btf kernel needs a JIT variant (no CUDA, no libLLVM >= 16 here)")
    return R.use_variant(v)
