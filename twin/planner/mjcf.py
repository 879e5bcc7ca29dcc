"""MuJoCo model of the rig, generated from a :class:`twin.planner.rig.Rig` (all dimensions in metres).

World frame as in docs/conventions.md: origin at the holder centre, z up, sample plane z = 0.

* world body (group 0): platform cylinder (top face at z = 0), holder frame (4 boxes, a square
  ring between the aperture and the outer edge, z in [0, frame_thickness]) and the rail
  (visual only).
* ``camera_carriage`` (hinge ``camera_rail`` about world z) carries the carriage box;
  its child ``camera_arm`` (hinge ``camera_incl`` about -y through the origin, so that the arm's
  +x axis points to (cos a, 0, sin a)) carries lens, body, boom and the site
  ``camera_optical_centre`` at (d, 0, 0). Camera-side geoms are in group 1.
* ``light_carriage`` / ``light_arm`` likewise (``light_rail``, ``light_incl``, site
  ``light_emitter``); light-side geoms are in group 2.

Safety envelope (MuJoCo >= 3.9 semantics, checked against the installed 4.0.1, see
doc/computation "margin and gap"): the margin and gap of the two geoms of a pair are *summed*;
a contact is reported when ``dist < margin + gap`` and is active when ``dist < margin``. Every
collision geom gets ``margin = safety_margin / 2`` and ``gap = (clearance_probe - safety_margin) / 2``,
so every pair closer than ``clearance_probe`` is reported with its distance and a contact is
active (the envelope is violated) exactly when ``dist < safety_margin``.

Collision filtering: geoms of one body never collide, nor do parent and child bodies (carriage
and its arm), except for children of the world body: so carriages collide with each other and with
the static geoms, and arms with everything outside their own side.
"""
from __future__ import annotations

import functools
import math
import os
from pathlib import Path

# MuJoCo picks its OpenGL backend when it is first imported: the program entry points set the
# default (twin.gl_env: MUJOCO_GL=osmesa, RIG_FACTS), not this module.
import mujoco
import numpy as np

from twin.errors import RigTwinError

# Cosmetic only (visual geoms and colours; no effect on collision or kinematics).
RAIL_TUBE_RADIUS = 0.02  # m, drawn rail cross-section
RAIL_SEGMENTS = 48  # capsules drawing the rail circle
COLOURS = {"static": "0.55 0.57 0.6 1", "frame": "0.25 0.6 0.3 1", "rail": "0.35 0.35 0.38 1",
           "camera": "0.2 0.35 0.75 1", "light": "0.85 0.6 0.15 1"}
# Discretisation of a boom arc into capsules: at most this angle per capsule (rad). With the
# default booms (25 deg) that is 5 capsules; the chord sags R (1 - cos(2.5 deg)) < 1 mm inside the arc.
BOOM_SEGMENT_MAX = math.radians(5.0)

GROUP = {"static": 0, "camera": 1, "light": 2}


def _f(*xs) -> str:
    """Numbers as MJCF text: 15 significant digits, so decimal rig values (mm, deg) come out exact,
    radians within 1e-15 relative; last-bit differences between libm builds almost never show."""
    return " ".join("0" if abs(x) < 1e-12 else f"{float(x):.15g}" for x in xs)  # < 1 pm: zero


def _boom_geoms(side: str, d: float, boom) -> list[str]:
    """Capsules along the arc of radius d + radius_offset from angle 0 to -span (arm x-z plane)."""
    r = d + boom.radius_offset
    n = max(1, math.ceil(boom.span / BOOM_SEGMENT_MAX - 1e-9))
    ang = np.linspace(0.0, -boom.span, n + 1)
    pts = [(r * math.cos(a), 0.0, r * math.sin(a)) for a in ang]
    return [f'<geom name="{side}_boom{k}" class="{side}" type="capsule" size="{_f(boom.thickness / 2)}" '
            f'fromto="{_f(*pts[k], *pts[k + 1])}"/>' for k in range(n)]


def _arm(rig, side: str, joints) -> str:
    g, arm = rig.geometry, rig.arms[side]
    c, d = g.carriage, arm.distance
    rail, incl = joints
    b = arm.body
    if side == "camera":
        inst = [f'<geom name="camera_lens" class="camera" type="cylinder" size="{_f(b.lens_diameter / 2)}" '
                f'fromto="{_f(d - b.lens_length, 0, 0, d, 0, 0)}"/>',
                f'<geom name="camera_body" class="camera" type="box" pos="{_f(d + b.body_size[0] / 2, 0, 0)}" '
                f'size="{_f(*(s / 2 for s in b.body_size))}"/>',
                f'<site name="camera_optical_centre" pos="{_f(d, 0, 0)}" size="0.01"/>']
    else:
        inst = [f'<geom name="light_body" class="light" type="cylinder" size="{_f(b.diameter / 2)}" '
                f'fromto="{_f(d, 0, 0, d + b.length, 0, 0)}"/>',
                f'<site name="light_emitter" pos="{_f(d, 0, 0)}" size="0.01"/>']
    arm_geoms = "\n        ".join(inst + _boom_geoms(side, d, arm.boom))
    return f"""
    <body name="{side}_carriage">
      <joint name="{rail.name}" type="hinge" axis="0 0 1" range="{_f(rail.lower, rail.upper)}"/>
      <geom name="{side}_carriage" class="{side}" type="box" pos="{_f(g.rail_radius, 0, g.rail_height + c.height / 2)}"
            size="{_f(c.width / 2, c.length / 2, c.height / 2)}"/>
      <body name="{side}_arm">
        <joint name="{incl.name}" type="hinge" axis="0 -1 0" range="{_f(incl.lower, incl.upper)}"/>
        {arm_geoms}
      </body>
    </body>"""


def build_mjcf(rig) -> str:
    """MJCF text of the rig model (metres, radians); deterministic for a given rig."""
    g = rig.geometry
    h = g.holder
    margin, gap = g.safety_margin / 2, (g.clearance_probe - g.safety_margin) / 2
    ht, wing = h.frame_thickness / 2, (h.frame_outer - h.aperture) / 4
    mid = h.aperture / 2 + wing  # centre line of each frame bar
    # bars along y at x = +-mid fit between the bars along x, which span the full outer width
    frame = [("xp", (mid, 0), (wing, h.aperture / 2)), ("xn", (-mid, 0), (wing, h.aperture / 2)),
             ("yp", (0, mid), (h.frame_outer / 2, wing)), ("yn", (0, -mid), (h.frame_outer / 2, wing))]
    frame_geoms = "\n    ".join(
        f'<geom name="holder_frame_{n}" class="frame" type="box" pos="{_f(x, y, ht)}" size="{_f(sx, sy, ht)}"/>'
        for n, (x, y), (sx, sy) in frame)
    a = np.linspace(0, 2 * math.pi, RAIL_SEGMENTS + 1)
    ring = [(g.rail_radius * math.cos(x), g.rail_radius * math.sin(x), g.rail_height - RAIL_TUBE_RADIUS) for x in a]
    ring[-1] = ring[0]  # closed exactly
    rail_geoms = "\n    ".join(  # rail top at rail_height, where the carriages ride
        f'<geom name="rail{k}" class="visual" type="capsule" size="{_f(RAIL_TUBE_RADIUS)}" '
        f'fromto="{_f(*ring[k], *ring[k + 1])}"/>' for k in range(RAIL_SEGMENTS))
    j = {s.name: s for s in rig.joints}
    arms = "".join(_arm(rig, side, (j[f"{side}_rail"], j[f"{side}_incl"])) for side in ("camera", "light"))
    coll = f'contype="1" conaffinity="1" margin="{_f(margin)}" gap="{_f(gap)}"'
    colliding = "\n".join(  # the colliding classes: (class, collision group)
        f'    <default class="{c}">\n      <geom {coll} group="{GROUP[grp]}" rgba="{COLOURS[c]}"/>\n    </default>'
        for c, grp in (("static", "static"), ("frame", "static"), ("camera", "camera"), ("light", "light")))
    return f"""<!-- Generated by twin.planner.mjcf.build_mjcf from {rig.source.name} (rig {rig.name}, sha256 {rig.sha256[:16]}).
     Do not edit: regenerate with twin.planner.mjcf.write_models. Units: metres, radians. -->
<mujoco model="{rig.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast"/>
  <size memory="4M"/>
  <default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="0" rgba="{COLOURS['rail']}"/>
    </default>
{colliding}
  </default>
  <worldbody>
    <geom name="platform" class="static" type="cylinder" pos="{_f(0, 0, -g.platform_thickness / 2)}"
          size="{_f(g.platform_radius, g.platform_thickness / 2)}"/>
    {frame_geoms}
    {rail_geoms}{arms}
  </worldbody>
  <keyframe>
    <key name="home" qpos="{_f(*rig.home)}"/>
  </keyframe>
</mujoco>
"""


def _scene_extras(rig) -> str:
    """Floor, lights and free-camera settings for pictures (everything here is visual only)."""
    g = rig.geometry
    reach = max(a.distance + a.boom.radius_offset + a.boom.thickness for a in rig.arms.values())
    floor_z = min(g.rail_height, -reach)  # below the rail and below anything an arm can reach
    extent = g.rail_radius + max(g.carriage.width, g.carriage.length)
    return f"""  <statistic center="{_f(0, 0, 0.3 * extent)}" extent="{_f(1.6 * extent)}"/>
  <visual>
    <global azimuth="135" elevation="-30" offwidth="1920" offheight="1080"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
    <quality shadowsize="4096"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.2 0.2 0.22" rgb2="0.28 0.28 0.3"
             width="512" height="512"/>
    <material name="floor" texture="floor" texrepeat="8 8" reflectance="0.05"/>
  </asset>
  <worldbody>
    <light name="key" pos="{_f(0, 0, 2 * extent)}" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" size="{_f(2 * extent, 2 * extent, 0.05)}" pos="{_f(0, 0, floor_z)}"
          material="floor" contype="0" conaffinity="0"/>
  </worldbody>
"""


def build_scene_mjcf(rig, include: str = "rig.xml") -> str:
    """MJCF text of the picture scene: includes the rig model file ``include``."""
    return f"""<!-- Generated by twin.planner.mjcf.write_models. Picture scene for rig {rig.name}:
     floor, lights, free camera. -->
<mujoco model="{rig.name} scene">
  <include file="{include}"/>
{_scene_extras(rig)}</mujoco>
"""


def write_models(rig, folder) -> tuple[Path, Path]:
    """Write ``rig.xml`` (the model) and ``scene.xml`` (includes it) into folder; returns both paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, text in (("rig.xml", build_mjcf(rig)), ("scene.xml", build_scene_mjcf(rig))):
        path = folder / name
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
        out.append(path)
    return tuple(out)


@functools.lru_cache(maxsize=8)
def _compile(rig_xml: str, scene_xml: str | None) -> mujoco.MjModel:
    if scene_xml is None:
        return mujoco.MjModel.from_xml_string(rig_xml)
    return mujoco.MjModel.from_xml_string(scene_xml, assets={"rig.xml": rig_xml.encode()})


def load_model(rig, scene: bool = False) -> mujoco.MjModel:
    """Compiled model of the rig (with floor and lights if ``scene``). Cached by the generated
    MJCF text, which follows rig.sha256 and also rigs modified in memory. Shared: do not modify."""
    return _compile(build_mjcf(rig), build_scene_mjcf(rig) if scene else None)


def render_rig_png(rig, q, path, width: int = 800, height: int = 600) -> Path:
    """Offscreen picture (PNG) of the rig at joint vector q (radians, JOINT_NAMES order) from the
    scene's free camera. Needs an OpenGL backend (MUJOCO_GL=osmesa and libosmesa6 without a display,
    set before mujoco is imported: twin.gl_env); raises RigTwinError without one."""
    from PIL import Image

    q = np.asarray(q, float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise RigTwinError(f"render_rig_png: q must be 4 finite joint values, got {q!r}")
    model = load_model(rig, scene=True)
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_forward(model, data)
    renderer_cls = getattr(mujoco, "Renderer", None)
    if renderer_cls is None:
        raise RigTwinError("MuJoCo rendering is unavailable in this installation (no mujoco.Renderer)")
    try:
        renderer = renderer_cls(model, height=height, width=width)
    except Exception as e:  # the GL backends raise ImportError, RuntimeError, FatalError...
        raise RigTwinError(f"no OpenGL backend for offscreen rendering (MUJOCO_GL="
                           f"{os.environ.get('MUJOCO_GL', '')!r}; install libosmesa6 and set "
                           f"MUJOCO_GL=osmesa before mujoco is imported, as the rigtwin program does: "
                           f"twin.gl_env): {e}") from None
    try:
        renderer.update_scene(data)
        pixels = renderer.render()
    finally:
        renderer.close()
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        Image.fromarray(pixels).save(tmp, format="PNG")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
