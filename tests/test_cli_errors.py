"""Bad input: one line naming the problem, exit code 2."""
import pytest

from rigtwin.cli import main
from twin.planner.rig import DEFAULT_RIG


def run(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


def test_unknown_pattern(capsys, tmp_path):
    code, err = run(capsys, ["plan", "--pattern", "spiral", "--out", str(tmp_path)])
    assert code == 2 and len(err) == 1 and "unknown pattern 'spiral'" in err[0]


def test_nan_direction(capsys, tmp_path):
    f = tmp_path / "d.csv"
    f.write_text("x,y,z\n0,0,1\nnan,0,1\n")
    code, err = run(capsys, ["plan", "--pattern", "file", "--directions", str(f), "--out", str(tmp_path / "o")])
    assert code == 2 and len(err) == 1 and "line 3: NaN" in err[0]


def test_direction_below_horizon(capsys, tmp_path):
    f = tmp_path / "d.json"
    f.write_text('{"views": [[0, 0, 1]], "lights": [[1, 0, 0.5], [1, 0, -0.2]]}')
    code, err = run(capsys, ["plan", "--pattern", "file", "--directions", str(f), "--out", str(tmp_path / "o")])
    assert code == 2 and len(err) == 1 and "lights[1]" in err[0] and "below the horizon" in err[0]


@pytest.mark.parametrize("field,needle", [
    ("    vel_deg_s: 23.0\n", "joints.camera_rail.vel_deg_s: missing"),
    ("  camera_distance_mm: 902          # thesis 3.1.1\n", "geometry.camera_distance_mm: missing"),
])
def test_rig_missing_field(capsys, tmp_path, field, needle):
    text = DEFAULT_RIG.read_text()
    assert field in text
    bad = tmp_path / "rig.yaml"
    bad.write_text(text.replace(field, "", 1))
    code, err = run(capsys, ["plan", "--rig", str(bad), "--out", str(tmp_path / "o")])
    assert code == 2 and len(err) == 1 and needle in err[0] and str(bad) in err[0]


def test_rig_bad_value(capsys, tmp_path):
    bad = tmp_path / "rig.yaml"
    bad.write_text(DEFAULT_RIG.read_text().replace("jerk_deg_s3: 230.0", "jerk_deg_s3: -1", 1))
    code, err = run(capsys, ["plan", "--rig", str(bad), "--out", str(tmp_path / "o")])
    assert code == 2 and "joints.camera_rail.jerk_deg_s3: must be > 0" in err[0]


def test_missing_rig_file(capsys, tmp_path):
    code, err = run(capsys, ["plan", "--rig", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "o")])
    assert code == 2 and "cannot read rig description" in err[0]


def test_bad_option_value(capsys, tmp_path):
    code, err = run(capsys, ["plan", "--n-views", "0", "--out", str(tmp_path)])
    assert code == 2 and "--n-views must be >= 1" in err[0]


def test_fit_density_reference_named(capsys, tmp_path):
    code, err = run(capsys, ["fit", "--truth", "scenes/default.yaml", "--model", "neural", "--density-reference",
                             "thesis", "--out", str(tmp_path / "m")])
    assert code == 2 and len(err) == 1 and "--density-reference applies to --model unified only" in err[0]
    code, err = run(capsys, ["fit", "--truth", "scenes/default.yaml", "--model", "unified", "--density-reference",
                             "spiral", "--out", str(tmp_path / "m")])
    assert code == 2 and len(err) == 1 and "--density-reference: unknown pattern 'spiral'" in err[0]
    assert not (tmp_path / "m").exists()


def test_fit_refine_steps_needs_the_unified_model(capsys, tmp_path):
    code, err = run(capsys, ["fit", "--truth", "scenes/default.yaml", "--model", "neural", "--refine-steps", "5",
                             "--out", str(tmp_path / "m")])
    assert code == 2 and len(err) == 1 and "--refine-steps applies to --model unified only" in err[0]
    assert not (tmp_path / "m").exists()
    code, err = run(capsys, ["fit", "--truth", "scenes/default.yaml", "--model", "unified", "--refine-steps", "-3",
                             "--out", str(tmp_path / "m")])
    assert code == 2 and len(err) == 1 and "--refine-steps must be >= 0, got -3" in err[0]


def test_exit_codes_say_what_went_wrong(tmp_path, capsys, monkeypatch):
    """Exit codes (twin.errors): 2 bad input, 3 a hardware fault, 4 an internal error (with its
    traceback), each with one line naming the command."""
    from firmware_bridge.driver import ServoFault
    from rigtwin import cmd_plan
    from twin.errors import EXIT_HARDWARE, EXIT_INPUT, EXIT_INTERNAL

    assert main(["plan", "--pattern", "nope", "--out", str(tmp_path / "p"), "--no-progress"]) == EXIT_INPUT

    def fault(args):
        raise ServoFault("camera_rail", 1, "hardware_error", "overload error; safe stop: torque off sent")

    monkeypatch.setattr(cmd_plan, "run", fault)
    assert main(["plan", "--out", str(tmp_path / "p")]) == EXIT_HARDWARE
    assert capsys.readouterr().err.strip().splitlines()[-1].startswith("rigtwin plan: error: servo camera_rail")

    def bug(args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(cmd_plan, "run", bug)
    assert main(["plan", "--out", str(tmp_path / "p")]) == EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err and err.strip().endswith("(a bug; the traceback is above)")


# ---------------------------------------------------------------------------------------------
# one line, exit code 2, no traceback: each refused where the value is parsed

def one_line(capsys, argv, *needles):
    code, err = run(capsys, argv)
    assert code == 2, (code, err)
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


@pytest.fixture(scope="module")
def tiny_plan(tmp_path_factory):
    """6 configurations (3 views x 2 lights), no calibration stage."""
    d = tmp_path_factory.mktemp("plan") / "plan"
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "2", "--no-calibration",
                 "--out", str(d), "--no-progress"]) == 0
    return d


def test_simulate_scheduler_nothing_listening(capsys, tmp_path, tiny_plan, monkeypatch):
    import time

    from twin import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    t0 = time.perf_counter()
    one_line(capsys, ["simulate", "--plan", str(tiny_plan), "--out", str(tmp_path / "s"), "--scale", "1/64",
                      "--spp", "1", "--scheduler", "tcp://127.0.0.1:1", "--no-progress"],
             "--scheduler tcp://127.0.0.1:1: cannot connect")
    assert time.perf_counter() - t0 < 20
    assert not (tmp_path / "s").exists()  # nothing written: a rerun with a good address starts clean


@pytest.mark.parametrize("configs,needle", [("99", "--configs 99: the plan has only 6 configurations"),
                                            ("2:99", "--configs 2:99: the plan has only 6"),
                                            ("4:2", "--configs 4:2: selects no configuration"),
                                            ("7,8", "--configs: ids [7, 8] are not in the plan")])
def test_simulate_configs_past_the_plan(capsys, tmp_path, tiny_plan, configs, needle):
    one_line(capsys, ["simulate", "--plan", str(tiny_plan), "--out", str(tmp_path / "s"), "--scale", "1/64",
                      "--spp", "1", "--configs", configs, "--no-progress"], needle)
    assert not (tmp_path / "s").exists()


def test_plan_out_is_a_file(capsys, tmp_path):
    f = tmp_path / "x"
    f.write_text("not a folder")
    one_line(capsys, ["plan", "--out", str(f), "--no-progress"], f"--out {f}: exists and is not a folder")
    assert f.read_text() == "not a folder"


@pytest.mark.parametrize("command", ["run", "simulate"])
@pytest.mark.parametrize("where", ["configurations", "calibration_stages"])
def test_nan_joint_in_plan(capsys, tmp_path, tiny_plan, command, where):
    import json
    import shutil

    d = tmp_path / "plan"
    shutil.copytree(tiny_plan, d)
    plan = json.loads((d / "plan.json").read_text())
    if where == "calibration_stages":
        plan["calibration_stages"] = [{"id": "modeling_0", "kind": "modeling", "joints": [0.0, 0.5, 0.0, 0.5]}]
        unit, target = "calibration stage modeling_0", plan["calibration_stages"][0]
    else:
        unit, target = f"configuration {plan['configurations'][2]['id']}", plan["configurations"][2]
    target["joints"][1] = float("nan")
    (d / "plan.json").write_text(json.dumps(plan))  # json writes NaN, and reads it back
    argv = (["run", str(d), "--backend", "sim", "--camera", "none", "--yes"] if command == "run"
            else ["simulate", "--plan", str(d), "--scale", "1/64", "--spp", "1"])
    one_line(capsys, [*argv, "--out", str(tmp_path / "s"), "--no-progress"], f"{unit}: joint camera_incl = nan")
    assert not (tmp_path / "s" / "journal.jsonl").exists()


@pytest.mark.parametrize("argv,needle", [
    (["fit", "--truth", "scenes/default.yaml", "--steps", "0"], "argument --steps: must be a positive integer, got 0"),
    (["fit", "--truth", "scenes/default.yaml", "--lr", "-1"], "argument --lr: must be a positive number, got -1"),
    (["fit", "--truth", "scenes/default.yaml", "--lr", "nan"], "argument --lr: expected a finite number"),
    (["fit", "--truth", "scenes/default.yaml", "--batch", "-5"], "argument --batch: must be a positive integer"),
    (["fit", "--truth", "scenes/default.yaml", "--heldout", "1"], "argument --heldout: must lie within [0, 1)"),
    (["fit", "--truth", "scenes/default.yaml", "--seed", "-1"], "argument --seed: must be 0 or a positive integer"),
    (["simulate", "--plan", "p", "--spp", "0"], "argument --spp: must be a positive integer, got 0"),
    (["simulate", "--plan", "p", "--scale", "0"], "argument --scale: must lie within (0, 1], got 0"),
    (["simulate", "--plan", "p", "--scale", "1/0"], "argument --scale: expected a number or a fraction"),
    (["run", "p", "--backend", "sim", "--camera", "none", "--time-scale", "0"],
     "argument --time-scale: must be a positive number, got 0"),
    (["run", "p", "--backend", "sim", "--camera", "none", "--spp", "-2"], "argument --spp: must be a positive integer"),
    (["emulate", "--rig", "r", "--link", "l", "--time-scale", "-1"], "argument --time-scale: must be a positive number"),
    (["render-check", "c", "m", "--spp", "0"], "argument --spp: must be a positive integer"),
    (["render-check", "c", "m", "--scale", "2"], "argument --scale: must lie within (0, 1]"),
    (["study", "angular", "--steps", "0"], "argument --steps: must be a positive integer"),
    (["study", "unified", "--variants", "0"], "argument --variants: must be a positive integer"),
    (["plan", "--exposure-scale", "0"], "argument --exposure-scale: must lie within (0, 1]"),
])
def test_numeric_option_refused_at_parse_time(capsys, tmp_path, argv, needle):
    one_line(capsys, [*argv, "--out", str(tmp_path / "o")], needle)
    assert not (tmp_path / "o").exists()


@pytest.fixture
def tiny_btf_dir(tmp_path, rng):
    """A BTF_DIR of 5 x 6 texels at 4 configurations."""
    from pipeline import btf_io
    from twin.planner.sampling import fibonacci_hemisphere

    recs = []
    for i, (v, lgt) in enumerate(zip(fibonacci_hemisphere(4), fibonacci_hemisphere(4, 0.5))):
        name = btf_io.texture_name(i, lgt, v)
        btf_io.write_exr(tmp_path / "btf" / "textures" / f"{name}.exr", rng.uniform(0, 1, (5, 6, 3)).astype("float32"))
        recs.append({"id": i, "name": name, "light_dir": lgt.tolist(), "view_dir": v.tolist()})
    btf_io.write_manifest(tmp_path / "btf", {"grid": {"shape": [5, 6]}, "configurations": recs})
    return tmp_path / "btf"


@pytest.mark.parametrize("window", ["0:4,0:7", "2:6,0:6"])
def test_fit_window_past_the_texture(capsys, tmp_path, tiny_btf_dir, window):
    one_line(capsys, ["fit", str(tiny_btf_dir), "--model", "pca", "--window", window, "--out", str(tmp_path / "m"),
                      "--no-progress"], f"--window {window}: past the 5x6 texels")
    assert not (tmp_path / "m").exists()


def test_fit_window_with_truth(capsys, tmp_path):
    one_line(capsys, ["fit", "--truth", "scenes/default.yaml", "--window", "0:4,0:4", "--out", str(tmp_path / "m")],
             "--window applies to a BTF_DIR or capture source")


@pytest.mark.parametrize("rows,needle", [
    ("az_deg,el_deg\n0,45\n10,400\n", "line 3: el_deg 400 outside [0, 90]"),
    ("az_deg,el_deg\n0,45\n10,-5\n", "line 3: el_deg -5 outside [0, 90]"),
    ("az_deg,el_deg\n400,45\n", "line 2: az_deg 400 outside [-360, 360]"),
])
def test_directions_angles_out_of_range(capsys, tmp_path, rows, needle):
    f = tmp_path / "d.csv"
    f.write_text(rows)
    one_line(capsys, ["plan", "--pattern", "file", "--directions", str(f), "--out", str(tmp_path / "o")], needle)


def test_directions_json_angle_out_of_range(capsys, tmp_path):
    f = tmp_path / "d.json"
    f.write_text('{"views": [{"az_deg": 0, "el_deg": 60}], "lights": [{"az_deg": 30, "el_deg": 45}, '
                 '{"az_deg": 30, "el_deg": 91}]}')
    one_line(capsys, ["plan", "--pattern", "file", "--directions", str(f), "--out", str(tmp_path / "o")],
             "lights[1]: el_deg 91 outside [0, 90]")


def test_readme_emulate_example_names_the_rig():
    from pathlib import Path

    lines = [ln for ln in (Path(__file__).parents[1] / "README.md").read_text().splitlines() if "rigtwin emulate" in ln]
    assert lines and all("--rig " in ln for ln in lines if "--link" in ln)


def test_plan_workers_negative(capsys, tmp_path):
    code, err = run(capsys, ["plan", "--workers", "-1", "--out", str(tmp_path / "o")])
    assert code == 2 and len(err) == 1 and "--workers" in err[0] and "-1" in err[0]
    assert not (tmp_path / "o").exists()
