"""Per-stage fidelity (issue 34, item 3): the twin camera's samples per pixel per kind of unit
(TwinCameraSettings.stage_spp), from the option to the renderer, and the presets' table of what
each stage renders at and why (workflow.validate.stage_fidelity). Nothing is rendered: a spy in
place of the renderer records the spp it is asked for and stops the command."""
from __future__ import annotations

import pytest

from rigtwin.cli import main
from twin.simulator import capture as C
from twin.simulator.camera_settings import UNIT_KINDS, CameraSettingsError, TwinCameraSettings
from workflow import validate as V


class Reached(BaseException):
    """The spy's stop (a BaseException: the CLI's error handling does not swallow it)."""


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    d = tmp_path_factory.mktemp("plan") / "plan"
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "2", "--out", str(d),
                 "--no-progress"]) == 0
    return d


@pytest.fixture
def spy(monkeypatch):
    seen = []

    def fake(*args, spp=None, **kw):
        seen.append(spp)
        raise Reached(spp)

    monkeypatch.setattr(C, "render_radiance", fake)
    return seen


def test_stage_spp_parses_and_names_what_is_wrong():
    c = TwinCameraSettings(spp=4, stage_spp="modeling=8, intrinsics=16")
    assert c.stage_spp == (("intrinsics", 16), ("modeling", 8))  # UNIT_KINDS' order, whatever the text's
    assert (c.spp_of("intrinsics"), c.spp_of("modeling"), c.spp_of("colorchecker"), c.spp_of(None)) == (16, 8, 4, 4)
    assert TwinCameraSettings(stage_spp={"modeling": 8}).stage_spp == (("modeling", 8),)
    assert TwinCameraSettings.from_dict(c.to_dict()) == c  # the record (twin.json) gives the settings back
    for bad, named in (("bogus=3", "bogus"), ("intrinsics=0", "intrinsics"), ("intrinsics=x", "intrinsics"),
                       ("intrinsics", "kind=N"), ({"modeling": 2.5}, "modeling")):
        with pytest.raises(CameraSettingsError, match=named):
            TwinCameraSettings(stage_spp=bad)


def test_each_unit_renders_at_its_kinds_spp(plan, spy):
    """render_unit asks the renderer for the unit kind's spp: an intrinsics stop at 16, a
    configuration at the session's 4."""
    import json

    p = json.loads((plan / "plan.json").read_text())
    intr = next(st for st in p["calibration_stages"] if st["kind"] == "intrinsics")
    from twin.planner.rig import DEFAULT_RIG
    from twin.simulator.scene import DEFAULT_SCENE

    base = C.task_base(DEFAULT_RIG, DEFAULT_SCENE, scale=1 / 64, spp=4, seed=0, variant=None, iso=100.0,
                       stage_spp=(("intrinsics", 16),))
    from twin.session import configuration_shots, stage_shots
    from twin.planner.rig import load_rig

    for unit, q, shots, want in ((intr, intr["joints"], stage_shots(intr), 16),
                                 (p["configurations"][0]["id"], p["configurations"][0]["joints"],
                                  configuration_shots(load_rig()), 4)):
        with pytest.raises(Reached):
            C.render_unit(dict(base, unit=unit, q=q, shots=shots, staging="/nonexistent-staging"))
        assert spy[-1] == want


def test_simulate_option_reaches_the_renderer(plan, spy, tmp_path):
    """`rigtwin simulate --stage-spp intrinsics=16 --spp 2`: the first unit (an intrinsics stop)
    is rendered at 16; a bad kind is refused before anything is written, naming it."""
    with pytest.raises(Reached):
        main(["simulate", "--plan", str(plan), "--out", str(tmp_path / "s"), "--scale", "1/64", "--spp", "2",
              "--stage-spp", "intrinsics=16", "--no-progress"])
    assert spy == [16]
    assert main(["simulate", "--plan", str(plan), "--out", str(tmp_path / "t"), "--scale", "1/64",
                 "--stage-spp", "bogus=3", "--no-progress"]) == 2
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("name", sorted(V.PRESETS))
def test_every_preset_states_each_stages_fidelity_and_why(name):
    p = V.PRESETS[name]
    rows = V.stage_fidelity(p)
    by = {r["stage"]: r for r in rows}
    for kind, stage, _what in V.CALIBRATION_UNITS:
        assert by[stage]["spp"] == dict(p.stage_spp).get(kind, p.spp)
        assert by[stage]["scale"] == p.scale  # one scale per session
    assert by["configurations"]["spp"] == p.spp and by["exposure"]["spp"] == p.exposure_spp
    for kind, _n in p.stage_spp:  # a stage off the preset's spp says why, from a measurement
        assert kind in UNIT_KINDS and kind != "configuration"
        assert (name, kind) in V.STAGE_SPP_REASONS
    assert all(r["reason"] and r["text"] for r in rows)
