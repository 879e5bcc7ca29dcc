import numpy as np
import pytest

from twin.gl_env import set_default_gl_backend
from twin.render.variant import llvm_safe

set_default_gl_backend()  # before any test imports mujoco (the rigtwin program does the same)
llvm_safe()  # DRJIT_LIBLLVM_PATH before any test module imports mitsuba (tests/test_btf_truth.py)


@pytest.fixture
def rng():
    """The one seeded generator of a test (STYLE: never a default-argument generator)."""
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def rig():
    from twin.rig import load_rig

    return load_rig()
