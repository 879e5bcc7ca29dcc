import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "osmesa")


@pytest.fixture
def rng():
    """The one seeded generator of a test (STYLE: never a default-argument generator)."""
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def rig():
    from twin.rig import load_rig

    return load_rig()
