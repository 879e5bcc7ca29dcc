"""`--variant` on every rendering command (issue 34 item 5): the name reaches the renderer, and a
CUDA variant on a machine without a GPU ends in one line naming it (exit 2, bad input).

"Reaches the renderer": the variant-setting function (twin.simulator.render.variant.use_variant,
every module's binding of it) is replaced by a spy that records the name it is given and stops
the command there (a BaseException, so the CLI's error handling does not swallow it). CUDA is
made to look present (drjit.has_backend), so the automatic choice would be cuda_ad_rgb: a command
that dropped ``--variant llvm_ad_rgb`` would hand the spy cuda_ad_rgb and fail; ``--variant
cuda_ad_rgb`` shows the name is accepted up to the renderer. Nothing is rendered.
"""
import shutil
import sys
from pathlib import Path

import pytest

from rigtwin.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCENE = str(ROOT / "scenes" / "default.yaml")


class Reached(BaseException):
    """The spy's stop: the command got as far as setting the Mitsuba variant."""


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    """6 configurations (3 views x 2 lights), no calibration stage."""
    d = tmp_path_factory.mktemp("plan") / "plan"
    assert main(["plan", "--pattern", "fibonacci", "--n-views", "3", "--n-lights", "2", "--no-calibration",
                 "--out", str(d), "--no-progress"]) == 0
    return d


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """A PCA model folder of the truth of an 8-texel crop (the btf material's input)."""
    d = tmp_path_factory.mktemp("model") / "m"
    assert main(["fit", "--truth", SCENE, "--sample", "2", "--crop", "8", "--model", "pca", "--latent", "4",
                 "--out", str(d), "--no-progress"]) == 0
    return d


@pytest.fixture(scope="module")
def placed_model():
    """The truth of sample 2's centred 8-texel crop at 12 x 12 directions as a sampled model that
    knows its grid and origin (what `fit` records), for render-check's BTF_OR_MODEL."""
    from dataclasses import replace

    from pipeline import render_check as RC
    from twin.planner.rig import load_rig
    from twin.planner.sampling import fibonacci_hemisphere
    from twin.simulator.scene import load_scene

    d = fibonacci_hemisphere(12, 0.1)
    L, V = d.repeat(len(d), 0), d[None].repeat(len(d), 0).reshape(-1, 3)
    m, grid, window = RC.truth_model(load_scene(SCENE), load_rig(), 2, L, V, crop=8)
    return replace(m, grid=grid, origin=window)


@pytest.fixture
def spy(monkeypatch):
    import drjit as dr

    import firmware_bridge.camera  # noqa: F401 - modules bind use_variant at import: bind before patching
    import pipeline.btf.truth  # noqa: F401
    import pipeline.render_check  # noqa: F401
    import twin.simulator.capture  # noqa: F401
    import twin.simulator.preview  # noqa: F401
    from twin.simulator.render import variant as V

    real_use, real_backend = V.use_variant, dr.has_backend
    seen = []

    def fake_use(name):
        seen.append(name)
        raise Reached(name)

    for m in list(sys.modules.values()):
        if getattr(m, "use_variant", None) is real_use:
            monkeypatch.setattr(m, "use_variant", fake_use)
    monkeypatch.setattr(dr, "has_backend", lambda b: True if b == dr.JitBackend.CUDA else real_backend(b))
    return seen


def _argv(command, tmp_path, plan, model, variant):
    out = str(tmp_path / "out")
    return {
        "simulate": ["simulate", "--plan", str(plan), "--out", out, "--scale", "1/64", "--spp", "1"],
        "run": ["run", str(plan), "--backend", "sim", "--camera", "twin", "--yes", "--time-scale", "1000",
                "--scale", "1/64", "--spp", "1", "--out", out],
        "render-check": ["render-check", SCENE, str(model), "--sample", "2", "--out", out, "--elevations", "45", "--shot", "0",
                         "--scale", "1/64", "--spp", "1"],
        "render-check --truth-dense": ["render-check", SCENE, "--truth-dense", "4", "--crop", "8", "--out", out,
                                       "--elevations", "45", "--shot", "0", "--scale", "1/64", "--spp", "1"],
        "fit --truth": ["fit", "--truth", SCENE, "--sample", "2", "--crop", "8", "--model", "pca", "--latent", "4",
                        "--out", out],
        "study": ["study", "angular", "--scene", SCENE, "--crop", "4", "--steps", "1", "--out", out],
    }[command] + ["--variant", variant, "--no-progress"]


COMMANDS = ("simulate", "run", "render-check", "render-check --truth-dense", "fit --truth", "study")


@pytest.mark.parametrize("variant", ["llvm_ad_rgb", "cuda_ad_rgb"])
@pytest.mark.parametrize("command", COMMANDS)
def test_variant_reaches_the_renderer(spy, tmp_path, plan, model, placed_model, monkeypatch, command, variant):
    if command == "render-check":  # BTF_OR_MODEL: a model placed on the holder's grid (closed_loop's renders)
        from pipeline.btf import render_model

        monkeypatch.setattr(render_model, "load_render_model", lambda *a, **k: placed_model)
    with pytest.raises(Reached):
        main(_argv(command, tmp_path, plan, model, variant))
    assert spy == [variant]


@pytest.mark.parametrize("variant", ["llvm_ad_rgb", "cuda_ad_rgb"])
def test_fit_preview_variant_reaches_the_renderer(spy, tmp_path, model, monkeypatch, variant):
    """`fit --preview`: the fit itself stubbed (a copy of a fitted model), the preview's render spied."""
    from pipeline.btf import fit as F

    class Data:
        name, n_angles, shape = "stub", 1, (8, 8)

    def fake_fit(data, *a, out_dir, **k):
        shutil.copytree(model, out_dir, dirs_exist_ok=True)
        return {"latent": 4, "rms": 0.0, "compression_ratio": 1.0, "n_coefficients": 1, "train_time_s": 0.0,
                "baselines": {}, "data": {"name": "stub", "n_configurations": 1, "shape": [8, 8]}}  # as fit_btf records

    monkeypatch.setattr(F, "truth_source", lambda *a, **k: Data())
    monkeypatch.setattr(F, "fit_btf", fake_fit)
    with pytest.raises(Reached):
        main(["fit", "--truth", SCENE, "--model", "pca", "--out", str(tmp_path / "m"), "--preview",
              "--variant", variant, "--no-progress"])
    assert spy == [variant]


def _has_cuda():
    from twin.simulator.render.variant import llvm_safe

    llvm_safe()
    import drjit as dr

    return dr.has_backend(dr.JitBackend.CUDA)


@pytest.mark.parametrize("command", COMMANDS + ("fit --preview",))
def test_cuda_variant_without_a_gpu_is_one_line(capsys, tmp_path, plan, model, command):
    if _has_cuda():
        pytest.skip("this machine has a CUDA device")
    argv = (_argv("fit --truth", tmp_path, plan, model, "cuda_ad_rgb") + ["--preview"] if command == "fit --preview"
            else _argv(command, tmp_path, plan, model, "cuda_ad_rgb"))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'cuda_ad_rgb': no CUDA device" in err[0], err
    assert not (tmp_path / "out" / "journal.jsonl").exists()


def test_default_variant_is_scoped_and_validated():
    from twin.simulator.render.variant import RenderError, choose_variant, default_variant

    auto = choose_variant()
    with default_variant("scalar_rgb"):
        assert choose_variant() == "scalar_rgb" and choose_variant(spectral=True) == "scalar_spectral"
        assert choose_variant("llvm_ad_rgb") == "llvm_ad_rgb"  # a name given wins
    assert choose_variant() == auto
    with pytest.raises(RenderError, match="'no_such_rgb' not available"):
        with default_variant("no_such_rgb"):
            pass
    assert choose_variant() == auto
