"""The OpenGL backend default for MuJoCo's offscreen pictures, for program entry points.

MuJoCo picks its OpenGL backend when ``mujoco`` is first imported, from ``MUJOCO_GL``. No
library module sets it (importing a package changes no environment variable): the entry points
(the ``rigtwin`` program, tests/conftest.py) call ``set_default_gl_backend`` before anything
imports mujoco. Without it, MuJoCo's own default applies and ``twin.planner.mjcf.render_rig_png``
raises a RigTwinError where no backend works.
"""
from __future__ import annotations

import os


def set_default_gl_backend(environ=None) -> None:
    """Offscreen pictures through Mesa's software renderer (RIG_FACTS: MUJOCO_GL=osmesa with
    Debian's libosmesa6), with PYOPENGL_PLATFORM=osmesa to match when there is no display. An
    explicit MUJOCO_GL or PYOPENGL_PLATFORM from the user wins."""
    env = os.environ if environ is None else environ
    env.setdefault("MUJOCO_GL", "osmesa")
    if not env.get("DISPLAY") and env["MUJOCO_GL"] == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
