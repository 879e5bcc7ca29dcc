import os

import dynamixel_sdk.port_handler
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


@pytest.fixture
def patient_sdk(monkeypatch):
    """The SDK's packet timeout (2 x its LATENCY_TIMER of 16 ms + 2 ms) widened to 2 x 100 ms, for
    the tests that check a fault-free emulated bus: the emulator's servos answer from a thread of
    this process, and on a loaded 2-core host that thread misses the 34 ms window now and then (a
    fresh clone's `make test` lost two status packets so; CI's tracking test 4 of 12 polls,
    2026-12-25), each a retry or a late reply. A missing servo still times out, in 202 ms; the
    fault tests keep the SDK's own timeout."""
    monkeypatch.setattr(dynamixel_sdk.port_handler, "LATENCY_TIMER", 100)
