import gc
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


@pytest.fixture(scope="module")
def frozen_gc():
    """For modules whose emulated servos answer from a thread of this process: the suite's heap
    (549k tracked objects by the firmware tests; a full collection took 346 ms there, measured
    2026-12-18) is moved to the permanent generation, so that no collection holds the GIL past
    the SDK's 38 ms packet timeout. Without it CI saw a sync read time out (COMM_RX_TIMEOUT) in
    the middle of a motion; a separate `rigtwin emulate` process has no such pause."""
    gc.collect()
    gc.freeze()
    yield
    gc.unfreeze()
