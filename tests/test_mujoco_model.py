"""The generated MuJoCo model: committed files, warnings, kinematics, envelope semantics, pictures."""
from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from twin.planner import mjcf
from twin.planner.kinematics import directions_from_joints
from twin.planner.rig import load_rig

RIG_MODELS = Path(__file__).resolve().parent.parent / "rig_models"
SCENES = sorted(RIG_MODELS.rglob("*.xml"))


def test_rig_models_has_models():  # cardinality: a missing model fails, never skips
    assert {p.name for p in SCENES} >= {"rig.xml", "scene.xml"}


@pytest.mark.parametrize("path", SCENES, ids=lambda p: str(p.relative_to(RIG_MODELS)))
def test_model_steps_without_warnings(path):
    """mujoco_menagerie style: every model file loads and steps with no MuJoCo warning."""
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    for key in range(max(model.nkey, 1)):
        if model.nkey:
            mujoco.mj_resetDataKeyframe(model, data, key)
        for _ in range(500):  # 1 s: the arms fall onto their end stops and touch each other
            mujoco.mj_step(model, data)
        warnings = {mujoco.mjtWarning(i).name: w.number for i, w in enumerate(data.warning) if w.number}
        assert not warnings, warnings
        assert np.all(np.isfinite(data.qpos))


@pytest.mark.parametrize("yaml_path", sorted(RIG_MODELS.rglob("rig.yaml")), ids=lambda p: p.parent.name)
def test_committed_model_matches_rig_yaml(yaml_path):
    r = load_rig(yaml_path)
    assert (yaml_path.parent / "rig.xml").read_text() == mjcf.build_mjcf(r), \
        "rig.xml is stale: regenerate with twin.planner.mjcf.write_models(load_rig(...), folder)"
    assert (yaml_path.parent / "scene.xml").read_text() == mjcf.build_scene_mjcf(r)


def test_write_models_round_trip(rig, tmp_path):
    rig_xml, scene_xml = mjcf.write_models(rig, tmp_path)
    assert rig_xml.read_text() == mjcf.build_mjcf(rig)
    m = mujoco.MjModel.from_xml_path(str(scene_xml))
    assert m.ngeom == mjcf.load_model(rig).ngeom + 1  # the floor


def test_joints_and_limits(rig):
    m = mjcf.load_model(rig)
    names = [m.joint(i).name for i in range(m.njnt)]
    assert names == ["camera_rail", "camera_incl", "light_rail", "light_incl"]
    assert list(m.jnt_qposadr) == [0, 1, 2, 3]
    # the MJCF holds 15 significant digits: angles up to 8 rad within 1e-14 rad
    np.testing.assert_allclose(m.jnt_range[:, 0], rig.lower, rtol=0, atol=1e-14)
    np.testing.assert_allclose(m.jnt_range[:, 1], rig.upper, rtol=0, atol=1e-14)
    np.testing.assert_allclose(m.key_qpos[0], rig.home, rtol=0, atol=1e-14)


def test_instrument_sites_match_kinematics(rig, rng):
    m = mjcf.load_model(rig)
    d = mujoco.MjData(m)
    cam, light = m.site("camera_optical_centre").id, m.site("light_emitter").id
    for q in rng.uniform(rig.lower, rig.upper, size=(200, 4)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        v, l_ = directions_from_joints(q)
        # both sides are exact trigonometry of the same angles and the distances are exact in
        # the MJCF text (0.902, 0.757): only float rounding remains, ~1e-15 m
        np.testing.assert_allclose(d.site_xpos[cam], v * rig.arms["camera"].distance, rtol=0, atol=1e-9)
        np.testing.assert_allclose(d.site_xpos[light], l_ * rig.arms["light"].distance, rtol=0, atol=1e-9)


def test_geom_groups_and_envelope_parameters(rig):
    m = mjcf.load_model(rig)
    g = rig.geometry
    for i in range(m.ngeom):
        name = m.geom(i).name
        if not m.geom_contype[i]:
            assert name.startswith("rail") and m.geom_conaffinity[i] == 0
            continue
        assert int(m.geom_type[i]) in (mujoco.mjtGeom.mjGEOM_BOX.value, mujoco.mjtGeom.mjGEOM_CYLINDER.value,
                                       mujoco.mjtGeom.mjGEOM_CAPSULE.value)  # convex primitives
        expected_group = 1 if name.startswith("camera") else 2 if name.startswith("light") else 0
        assert m.geom_group[i] == expected_group, name
        # per-geom halves: MuJoCo sums margin and gap over the two geoms of a pair
        assert m.geom_margin[i] == pytest.approx(g.safety_margin / 2, abs=1e-12)
        assert m.geom_gap[i] == pytest.approx((g.clearance_probe - g.safety_margin) / 2, abs=1e-12)


def _same_direction_offset_state(rig, offset):
    """Camera at (az 0, el 45 deg); light pointing at azimuth `offset` over the zenith (carriages
    opposite each other), so that only lens and light body come close."""
    return np.array([0.0, math.radians(45), math.pi + offset, math.pi - math.radians(45)])


def test_mujoco_contacts_follow_the_envelope(rig):
    """With the model's margin/gap, mj_collision reports a pair within the probe and marks it active
    exactly below the safety margin (checked on the cylinder pair lens / light body, whose MuJoCo
    collider is GJK and agrees with mj_geomDistance)."""
    from scipy.optimize import brentq

    m = mjcf.load_model(rig)
    d = mujoco.MjData(m)
    g1, g2 = m.geom("camera_lens").id, m.geom("light_body").id
    g = rig.geometry

    def dist(offset):
        d.qpos[:] = _same_direction_offset_state(rig, offset)
        mujoco.mj_kinematics(m, d)
        return mujoco.mj_geomDistance(m, d, g1, g2, 1.0, None)

    for target, reported, active in ((0.5 * g.safety_margin, True, True),
                                     (0.5 * (g.safety_margin + g.clearance_probe), True, False),
                                     (1.2 * g.clearance_probe, False, False)):
        off = brentq(lambda o: dist(o) - target, 1e-3, 1.0, xtol=1e-12)
        dist(off)
        mujoco.mj_collision(m, d)
        cons = [c for c in d.contact if {int(c.geom1), int(c.geom2)} == {g1, g2}]
        assert bool(cons) == reported, target
        for c in cons:
            assert c.includemargin == pytest.approx(g.safety_margin, abs=1e-12)
            # GJK distance of the convex collider: its tolerance (ccd_tolerance 1e-6) bounds the error
            assert c.dist == pytest.approx(target, abs=1e-5)
            assert (c.exclude == 0) == active


def test_only_cross_pairs_collide(rig, rng):
    """Parent/child filtering keeps each side (carriage + arm) from colliding with itself, while
    carriages (children of the world body) still meet the static geoms and each other; the
    collider checks a superset of the pairs MuJoCo lets through."""
    from twin.planner.collision import RigCollider

    margin = f'margin="{mjcf._f(rig.geometry.safety_margin / 2)}"'
    xml = mjcf.build_mjcf(rig)
    assert margin in xml
    m = mujoco.MjModel.from_xml_string(xml.replace(margin, 'margin="5"'))  # every allowed pair in reach
    d = mujoco.MjData(m)
    seen = set()
    for q in rng.uniform(rig.lower, rig.upper, size=(20, 4)):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        seen |= {tuple(sorted((int(c.geom1), int(c.geom2)))) for c in d.contact}
    groups = {tuple(sorted((int(m.geom_group[a]), int(m.geom_group[b])))) for a, b in seen}
    assert groups == {(0, 1), (0, 2), (1, 2)}  # never (1, 1) or (2, 2): no self-collision
    names = {frozenset((m.geom(a).name, m.geom(b).name)) for a, b in seen}
    assert frozenset(("camera_carriage", "platform")) in names
    assert frozenset(("camera_carriage", "light_carriage")) in names
    c = RigCollider(rig)
    checked = {frozenset((c.geom_names[a], c.geom_names[b])) for a, b in zip(c._ia, c._ib)}
    assert names <= checked


def test_render_png(rig, tmp_path):
    from PIL import Image

    from twin.errors import RigTwinError

    path = tmp_path / "rig.png"
    try:
        mjcf.render_rig_png(rig, [0.3, math.radians(35), 2.2, math.radians(60)], path, width=320, height=240)
    except RigTwinError as e:
        if "OpenGL" in str(e):
            pytest.skip(f"no OpenGL backend on this machine: {e}")
        raise
    img = np.asarray(Image.open(path))
    assert img.shape == (240, 320, 3)
    assert img.std() > 10  # not a blank frame
    assert not list(tmp_path.glob(".*.tmp"))
