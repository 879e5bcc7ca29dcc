"""The real rig's imperfections in the twin (issue 35): the scene's fields and their sourced
defaults, each model's figures, and, rendered at 1/32 scale and 1 spp (a few seconds a unit),
that switching one on changes the figure it should and only that."""
import json
import math

import numpy as np
import pytest
import yaml

from twin.simulator import imperfections as I
from twin.simulator.scene import DEFAULT_SCENE, SceneError, load_scene, scene_from_dict

SCALE, SPP = 1 / 32, 1


def _scene_dict(imp):
    d = yaml.safe_load(DEFAULT_SCENE.read_text())
    if imp is not None:
        d["imperfections"] = imp
    return d


def _scene(imp):
    return scene_from_dict(_scene_dict(imp), base=DEFAULT_SCENE.parent)


def test_default_scene_is_ideal_and_default_means_the_sourced_magnitudes():
    assert not load_scene().imperfections.any()
    s = _scene("default")
    for n in I.Imperfections.NAMES:
        assert getattr(s.imperfections, n) == I.DEFAULTS[n]
        assert I.SOURCES[n]
    assert s.stray_radiance == I.STRAY_RADIANCE_W_M2_SR  # the stray light renders through the scene's field
    assert I.DEFAULTS["servo"].backlash == pytest.approx(math.radians(0.25))  # e-manual: 15 arcmin


def test_scenes_imperfect_is_the_default_scene_with_every_imperfection_on():
    """scenes/imperfect.yaml: every imperfection at its default, nothing else changed."""
    imp = load_scene(DEFAULT_SCENE.parent / "imperfect.yaml")
    ideal = load_scene()
    assert all(getattr(imp.imperfections, n) == I.DEFAULTS[n] for n in I.Imperfections.NAMES)
    for f in ("samples", "frame", "led", "ceiling", "optics", "mechanics", "colorchecker", "target", "max_depth"):
        if f == "samples":
            assert all(np.array_equal(a.maps["height"], b.maps["height"]) for a, b in zip(imp.samples, ideal.samples))
        else:
            assert getattr(imp, f) == getattr(ideal, f), f


def test_fields_override_the_default_and_errors_name_the_field():
    s = _scene({"led": {"warmup": 0.1, "rate_rgb_per_h": [0, 0, -0.01]}, "servo": "default", "creep": "none"})
    assert s.imperfections.led.warmup == 0.1 and s.imperfections.led.warmup_tau == I.LED_WARMUP_TAU_S
    assert s.imperfections.led.rate_rgb[2] == pytest.approx(-0.01 / 3600)
    assert s.imperfections.servo == I.DEFAULTS["servo"] and s.imperfections.creep is None
    with pytest.raises(SceneError, match=r"imperfections.led.warmup_s: unknown field"):
        _scene({"led": {"warmup_s": 1}})
    with pytest.raises(SceneError, match=r"imperfections.wobble: unknown field"):
        _scene({"wobble": "default"})
    with pytest.raises(SceneError, match=r"imperfections.creep.sink_mm: must lie within"):
        _scene({"creep": {"sink_mm": 50}})
    d = _scene_dict({"stray": "default"})
    d["stray"] = {"radiance_w_m2_sr": 0.01}
    with pytest.raises(SceneError, match=r"stray.radiance_w_m2_sr: given twice"):
        scene_from_dict(d, base=DEFAULT_SCENE.parent)


def test_servo_stops_within_the_datasheets_resolution_and_backlash(rig, rng):
    sv = I.DEFAULTS["servo"]
    bound = I.servo_bound(sv, rig)
    # the joint's share of the servo's 0.25 deg backlash (gear 10) plus 3 ticks: goal rounding,
    # settle, the encoder's rounding (4096 ticks a servo turn)
    tick = 2 * math.pi / 4096 / 10
    assert bound == pytest.approx(math.radians(0.25) / 2 / 10 + (0.5 + 1.0 + 0.5) * tick)
    q = np.radians([10.0, 30.0, 200.0, 45.0])
    errs = np.array([I.servo_stop(sv, rig, q, rng)[1] - q for _ in range(400)])
    assert np.all(np.abs(errs) <= bound + 1e-12)
    # the reported stops spread over most of the stop's half-width (backlash / 2 + 1 settle tick,
    # 2.42 ticks; 400 draws of the two uniforms reach beyond 70 % of it on every joint)
    w = I.stop_half_width_ticks(sv) * tick
    assert np.all(np.abs(errs).max(0) > 0.7 * w)
    # reported positions are whole ticks
    t = errs / tick + q / tick
    assert np.allclose(t, np.round(t), atol=1e-6)


def test_sag_grows_with_inclination_and_load(rig):
    sag = I.DEFAULTS["sag"]
    flat = I.sag_offsets(sag, rig, np.radians([0.0, 0.0, 90.0, 0.0]))
    up = I.sag_offsets(sag, rig, np.radians([0.0, 90.0, 90.0, 90.0]))
    mid = I.sag_offsets(sag, rig, np.radians([0.0, 60.0, 90.0, 60.0]))
    assert flat[0] == flat[2] == 0.0 and np.all(flat[[1, 3]] < 0)  # only the inclinations, towards the horizon
    assert np.allclose(up, 0.0, atol=1e-12)
    assert mid[1] == pytest.approx(flat[1] * 0.5)  # cos 60 deg
    # camera arm: g (1.555 kg x 0.902 m + 1 kg x 0.451 m) x 1e-4 rad/(N m) = 0.104 deg when horizontal
    assert math.degrees(-flat[1]) == pytest.approx(9.81 * (1.555 * 0.902 + 0.451) * 1e-4 * 180 / math.pi, rel=1e-9)
    heavy = I.sag_offsets(I.ArmSag(sag.compliance, 2 * sag.camera_payload, sag.light_payload, 0.0), rig,
                          np.radians([0.0, 0.0, 90.0, 0.0]))
    light = I.sag_offsets(I.ArmSag(sag.compliance, sag.camera_payload, sag.light_payload, 0.0), rig,
                          np.radians([0.0, 0.0, 90.0, 0.0]))
    assert heavy[1] == pytest.approx(2 * light[1])


def test_led_warm_up_and_drift_and_creep_over_time():
    led = I.DEFAULTS["led"]
    assert np.allclose(I.led_gain(led, 0.0), 1.03)
    assert np.allclose(I.led_gain(led, 900.0), 1 + 0.03 / math.e, rtol=1e-3)  # one time constant (drift 0.03 %)
    g = I.led_gain(led, 48 * 3600.0)  # 48 h: the warm-up gone, the drift -2.4 / -4.8 / -9.6 %
    assert np.allclose(g, [1 - 0.024, 1 - 0.048, 1 - 0.096], atol=1e-9)
    c = I.DEFAULTS["creep"]
    assert I.creep_sink(c, 0.0) == 0.0
    assert I.creep_sink(c, 6 * 3600.0) == pytest.approx(1e-4 * (1 - 1 / math.e))


def test_glare_falls_with_the_leds_angle_from_the_view(rig):
    s = _scene("default")
    near = I.glare_veil(I.DEFAULTS["glare"], s, rig, np.radians([0.0, 30.0, 8.0, 30.0]))
    far = I.glare_veil(I.DEFAULTS["glare"], s, rig, np.radians([0.0, 30.0, 180.0, 30.0]))
    assert near > 10 * far > 0
    # the camera's own LED-lit Spectralon reads 0.99 E0 / pi = 0.63 W/m^2/sr: the veil is a
    # fraction of a per mille (assumed spill and glare spread, twin.simulator.imperfections)
    assert near < 1e-3 * 0.63


# ---------------------------------------------------------------------------------------------
# rendered: one configuration through twin.simulator.capture.render_unit


@pytest.fixture(scope="module")
def plan_dir(tmp_path_factory):
    from rigtwin.cli import main

    root = tmp_path_factory.mktemp("imperfect_plan")
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "4", "--n-lights", "4", "--out", str(root / "plan"),
                 "--modeling-views", "0", "--target-views", "3", "--no-photon-transfer", "--no-progress",
                 "--workers", "0"]) == 0
    return root / "plan"


def _render(tmp_path, plan_dir, imp, unit_index=0, t_s=None, name="s"):
    """render_unit of configuration unit_index (or a calibration stage, a str id) of the plan:
    (per shot CFA arrays, the result)."""
    from pipeline.raw import read_raw
    from twin.session import configuration_shots, stage_shots
    from twin.simulator.capture import render_unit, task_base
    from twin.planner.rig import load_rig

    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(_scene_dict(imp)))
    plan = json.loads((plan_dir / "plan.json").read_text())
    rig = load_rig()
    if isinstance(unit_index, str):
        unit = next(s for s in plan["calibration_stages"] if s["id"] == unit_index)
        q, shots = unit["joints"], stage_shots(unit)
    else:
        c = plan["configurations"][unit_index]
        unit, q, shots = c["id"], c["joints"], configuration_shots(rig)
    # the scene's folder for its map paths: the default scene's (procedural samples need none)
    task = dict(task_base(rig.source, path, scale=SCALE, spp=SPP, seed=3, variant=None, iso=100.0), unit=unit, q=q,
                shots=shots, staging=str(tmp_path / f"stage_{name}"))
    if t_s is not None:
        task["t_s"] = t_s
    res = render_unit(task)
    return [read_raw(f).cfa.astype(np.float64) for f in res["files"]], res, shots


def test_led_drift_scales_the_led_shots_only(tmp_path, plan_dir):
    """LED drift on, at 10 h: the primary stack's raw values scale by the gain (a grey drift:
    every CFA channel by the same gain, within the shot noise; the default drift: blue falls
    fastest, and the camera's channels mix Rec.709's, so each channel's ratio lies between the
    gains), the modeling shot (ceiling light) and the stop are untouched."""
    ideal, _, shots = _render(tmp_path, plan_dir, None, name="ideal")
    t = 10 * 3600.0
    grey, r1, _ = _render(tmp_path, plan_dir, {"led": {"rate_rgb_per_h": [-0.002] * 3}}, t_s=t, name="grey")
    drift, _, _ = _render(tmp_path, plan_dir, {"led": "default"}, t_s=t, name="drift")
    st = r1["imperfections"]
    assert st["q_render"] == st["q_reached"] == st["q_true"]  # the pose is not touched
    for k, s in enumerate(shots):
        if s["light"] == "ceiling":
            assert np.array_equal(ideal[k], grey[k]) and np.array_equal(ideal[k], drift[k])
    # the brightest LED shot that clips nowhere (clipped pixels do not scale)
    led = [i for i, s in enumerate(shots) if s["light"] == "led"]
    clip = max(ideal[i].max() for i in led)
    k = max((i for i in led if ideal[i].max() < 0.9 * clip), key=lambda i: ideal[i].mean())
    g_grey = I.led_gain(I.LedDrift(I.LED_WARMUP, I.LED_WARMUP_TAU_S, (-0.002 / 3600,) * 3), t)[0]
    g = I.led_gain(I.DEFAULTS["led"], t)
    ratios = []
    for dy, dx in ((0, 0), (0, 1), (1, 1)):  # RGGB: R, G, B
        a = ideal[k][dy::2, dx::2]
        sel = a > 0.2 * a.max()
        # 1/32 scale, hundreds of pixels over 20 % of the peak: the ratio's shot noise is < 0.1 %
        assert grey[k][dy::2, dx::2][sel].sum() / a[sel].sum() == pytest.approx(g_grey, abs=2e-3)
        ratios.append(drift[k][dy::2, dx::2][sel].sum() / a[sel].sum())
    assert g.min() - 2e-3 <= min(ratios) and max(ratios) <= g.max() + 2e-3
    assert ratios[0] - ratios[2] > 2e-3  # the colour drift shows: red kept, blue lost


def test_servo_error_moves_the_reached_joints_in_the_journal_within_the_datasheets_bounds(tmp_path, plan_dir):
    """rigtwin simulate with the servo error: every unit's journaled joints_reached differ from
    the plan's by at most the datasheet bound, the truth's poses follow the true stop, the
    reflectance truth stays at the plan's light; without it the journal holds the plan's joints."""
    from twin.journal import read_journal
    from twin.planner.rig import load_rig
    from twin.simulator.camera_settings import TwinCameraSettings
    from twin.simulator.capture import simulate

    rig = load_rig()
    bound = I.servo_bound(I.DEFAULTS["servo"], rig)
    plan = json.loads((plan_dir / "plan.json").read_text())
    joints = {c["id"]: c["joints"] for c in plan["configurations"]}
    joints.update({s["id"]: s["joints"] for s in plan["calibration_stages"]})
    for name, imp in (("servo", {"servo": "default"}),):
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(_scene_dict(imp)))
        simulate(path, plan_dir, tmp_path / name, camera=TwinCameraSettings(scale=SCALE, spp=SPP, seed=1, truth_supersample=1),
                 configs="2", calibration=False, progress=False)
        recs, _ = read_journal(tmp_path / name / "journal.jsonl")
        d = np.array([np.asarray(r["joints_reached"]) - joints[r["id"]] for r in recs])
        truth = json.loads((tmp_path / name / "truth" / "configurations" / f"c{recs[0]['id']:04d}.json").read_text())
        assert np.all(np.abs(d) <= bound + 1e-12) and np.any(np.abs(d) > 0.2 * bound)
        jt = np.asarray(truth["joints_true"]) - np.asarray(truth["joints"])
        assert np.all(np.abs(jt) <= bound) and np.any(jt != 0)
    # the truth's poses are the true stop's (the ideal twin's: the plan's joints)
    from twin.simulator.render import poses_truth

    scene = load_scene(tmp_path / "servo.yaml")
    assert truth["poses"] == poses_truth(scene, rig, np.asarray(truth["joints_true"]))
    assert truth["poses"] != poses_truth(scene, rig, np.asarray(truth["joints"]))
    # the ideal twin: no state, the stop on the plan's joints
    _, r, _ = _render(tmp_path, plan_dir, None, name="ideal")
    assert "imperfections" not in r


def test_creep_moves_the_samples_not_the_spectralon(tmp_path, plan_dir):
    """Creep on at 24 h (0.098 mm sunk): the samples' LED images change, the Spectralon stage's
    do not (no sample in it)."""
    t = 24 * 3600.0
    a, _, shots = _render(tmp_path, plan_dir, None, name="ideal")
    b, r, _ = _render(tmp_path, plan_dir, {"creep": "default"}, t_s=t, name="creep")
    assert r["imperfections"]["sink"] == pytest.approx(1e-4 * (1 - math.exp(-4)))
    assert not np.array_equal(a[0], b[0])
    sa, _, _ = _render(tmp_path, plan_dir, None, "spectralon", name="sp_ideal")
    sb, _, _ = _render(tmp_path, plan_dir, {"creep": "default"}, "spectralon", t_s=t, name="sp_creep")
    assert all(np.array_equal(x, y) for x, y in zip(sa, sb))


def test_stray_light_and_glare_add_light(tmp_path, plan_dir):
    """Stray light raises every shot (the ceiling's too); the veiling glare only the LED shots,
    uniformly: the dark pixels outside the region gain the veil."""
    a, _, shots = _render(tmp_path, plan_dir, None, name="ideal")
    g, r, _ = _render(tmp_path, plan_dir, {"glare": "default"}, name="glare")
    veil = np.asarray(r["imperfections"]["veil_rgb"])
    assert np.all(veil > 0)
    for k, s in enumerate(shots):
        if s["light"] == "ceiling":
            assert np.array_equal(a[k], g[k])
    k = max(i for i, s in enumerate(shots) if s["light"] == "led")  # the longest exposure
    assert g[k].mean() > a[k].mean()
    st, _, _ = _render(tmp_path, plan_dir, {"stray": "default"}, name="stray")
    m = next(i for i, s in enumerate(shots) if s["light"] == "ceiling")
    assert st[m].mean() > a[m].mean() and st[k].mean() > a[k].mean()


@pytest.mark.slow  # 9 tiny sessions shot, processed and evaluated: about 6 minutes on 2 cores
def test_budget_rows_change_what_they_should(tmp_path):
    """rigtwin study budget on a tiny plan (1 configuration at 1/16, 4 spp, 3 target views, no
    modeling views): every row with its source; the LED drift moves the reflectance's scale,
    not the pose; the servo error moves the pose; the reference stops take most of the drift's
    scale error out (a strong warm-up, 20 % with a 5 min time constant, so that the drift
    dominates the 1/16 scale's noise)."""
    from rigtwin.cli import main

    assert main(["plan", "--pattern", "fibonacci", "--n-views", "4", "--n-lights", "4", "--out", str(tmp_path / "plan"),
                 "--modeling-views", "0", "--target-views", "3", "--no-photon-transfer", "--no-progress",
                 "--workers", "0"]) == 0
    scene = tmp_path / "scene.yaml"
    scene.write_text(yaml.safe_dump(_scene_dict({"led": {"warmup": 0.2, "warmup_tau_s": 300}})))
    assert main(["study", "budget", "--scene", str(scene), "--plan", str(tmp_path / "plan"), "--configs", "0,1",
                 "--scale", "1/16", "--spp", "4", "--drift-every-h", "0.01", "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    res = json.loads((tmp_path / "b" / "budget.json").read_text())
    rows = {r["row"]: r for r in res["rows"]}
    assert set(rows) == {*I.Imperfections.NAMES, "all", "led+reference"}
    assert all(r["source"] for r in rows.values())
    assert "the scene's" in rows["led"]["source"] and rows["servo"]["source"].endswith("(default)")
    led = rows["led"]["change"]
    assert led["pose_rot_err_deg"] == 0.0 and led["pose_trans_err_mm"] == 0.0
    assert rows["led"]["figures"]["reflectance_scale_err"] > 5e-3
    assert rows["servo"]["change"]["pose_rot_err_deg"] != 0.0
    fixed = rows["led+reference"]["figures"]["reflectance_scale_err"]
    assert fixed < 0.5 * rows["led"]["figures"]["reflectance_scale_err"]
    assert (tmp_path / "b" / "budget.png").stat().st_size > 1000
    assert "| led+reference |" in (tmp_path / "b" / "budget.md").read_text()


def test_emulated_servos_report_their_stop_error(rig, rng):
    """The emulated X540 lands within the stop's half-width of each goal (drawn once per goal)
    and reports it as its Present Position (whole ticks); without a stop error, on the goal."""
    from firmware_bridge import control_table as ct
    from firmware_bridge.emulated_servo import EmulatedServo
    from firmware_bridge.emulator import Emulator

    w = I.stop_half_width_ticks(I.DEFAULTS["servo"])
    assert w == pytest.approx(0.125 / 360 * 4096 + 1.0)  # half the 0.25 deg backlash + 1 tick
    for err in (None, lambda: rng.uniform(-w, w)):
        s = EmulatedServo(1, "XM540-W150", ticks=1000, operating_mode=ct.OP_EXT_POSITION)
        s.stop_error = err
        s.write(ct.addr("torque_enable"), ct.encode(1, 1), 0.0)
        d, t = [], 0.0
        for goal in 1000 + 37 * np.arange(1, 41):
            s.write(ct.addr("goal_position"), ct.encode(int(goal), 4), t)
            t += 2.0
            s.refresh(t)
            s.refresh(t + 0.5)  # at rest: the stop does not wander
            d.append(s.get("present_position") - goal)
        d = np.array(d)
        if err is None:
            assert np.all(d == 0)
        else:
            assert np.all(np.abs(d) <= w + 0.5) and np.count_nonzero(d) > 20
    emu = Emulator(rig, stop_error=(w, rng))
    assert all(sv.stop_error is not None for sv in emu.servos.values())


@pytest.mark.slow  # a small session shot (3 target views, 4 reference stacks, 4 configurations): 160 s at load 15
def test_drift_references_measure_the_leds_gain(tmp_path, plan_dir):
    """A session with drift-reference stops (a grey LED drift: a 20 % warm-up of 2 min and
    -1 %/h, the same in every channel): pipeline.drift measures each stop's gain against the
    Spectralon stage as the model's ratio (within 1.2 %: at 1/32 scale and 1 spp each stack's
    render carries its own Monte Carlo noise, measured 0.3-0.6 % on the plate's mean, against a
    drift of 8.5 %), and gives the configurations the interpolation at their times."""
    import shutil

    from pipeline.drift import drift_gains
    from pipeline.process import _noise_fn
    from pipeline.process_options import ProcessOptions
    from pipeline.session import read_session_input
    from twin.journal import read_journal
    from twin.planner.calibration_plan import add_drift_references
    from twin.simulator.camera_settings import TwinCameraSettings
    from twin.simulator.capture import simulate

    ref_plan = tmp_path / "plan"
    shutil.copytree(plan_dir, ref_plan)
    plan = json.loads((plan_dir / "plan.json").read_text())
    # a stop every 120 s, in the warm-up too (its default 900 s would leave one stop, the last, in
    # this 11-minute plan): 4 stops, all shot after the 4 configurations at their plan times
    (ref_plan / "plan.json").write_text(json.dumps(add_drift_references(plan, 120.0, warmup_every_s=120.0)))
    led = {"warmup": 0.2, "warmup_tau_s": 120, "rate_rgb_per_h": [-0.01] * 3}
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(_scene_dict({"led": led})))
    simulate(path, ref_plan, tmp_path / "cap", camera=TwinCameraSettings(scale=SCALE, spp=SPP, seed=2, truth_supersample=1),
             configs="0:4", progress=False)
    sess = read_session_input(tmp_path / "cap", log=lambda m: None)
    opts = ProcessOptions()
    width = 8688 * SCALE
    noise = _noise_fn({"datasheet": True, "rig": str(sess.rig.source), "physical": str(sess.physical.source),
                       "width_px": int(round(width))})
    d = drift_gains(sess, noise, opts)
    recs, _ = read_journal(tmp_path / "cap" / "journal.jsonl")
    t = {r["id"]: r["t_start"] for r in recs}
    model = load_scene(path).imperfections.led
    g = lambda s: I.led_gain(model, t[s])[0]  # noqa: E731
    refs = [u.id for u in sess.stage_units("drift_reference")]
    assert len(refs) >= 2
    want = [1.0] + [g(r) / g("spectralon") for r in refs]
    assert np.allclose(np.asarray(d["reference_gains"]), np.asarray(want)[:, None], atol=1.2e-2)
    assert abs(want[-1] - 1) > 0.02  # the drift is there to be measured
    rg = np.asarray(d["reference_gains"])
    for u in sess.configurations:  # each channel its own stops' gains, linear in time
        want_u = [np.interp(t[u.id], d["times_s"], rg[:, c]) for c in range(3)]
        assert np.allclose(d["gains"][str(u.id)], want_u, atol=1e-12)
