"""rigtwin render-check: the closed loop from a captured (here: the truth's) BTF back to the photo."""
import json

import pytest

from rigtwin.cli import main

# the twin's truth at dense angles around the photo as the btf material, against the twin's photo
# of the true sample: 1/16 scale, 4 spp (about 140 sample pixels at 45 deg)
ARGS = ["render-check", "scenes/default.yaml", "--truth-dense", "6", "--elevations", "45", "--shot", "0",
        "--spp", "4", "--no-progress"]


def test_render_check_of_the_truth_is_within_the_render_noise(tmp_path):
    """Rendered through the btf material, the truth's own BTF differs from the photo of the true
    sample by less than two photos of the true sample with different seeds do (measured 0.209
    against 0.370; 0.246 with texel-centre values): a wrong lookup (angles, texels, units) would put it far above."""
    assert main(ARGS + ["--scale", "1/16", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "render_check.json").read_text())
    (c,) = res["configurations"]
    assert c["pixels"] > 100 and abs(c["view_elevation_deg"] - 45) < 1e-6
    assert 0 < c["rel_rms"] < c["noise_rel_rms"], c
    assert 0 < c["ssim"] <= 1
    assert res["rel_rms_max_above_20deg"] == c["rel_rms"]


def test_render_check_with_no_sample_pixel_says_so(tmp_path, capsys):
    """At 1/64 scale an 8-texel crop covers no pixel: one line, exit 2, nothing written
    (it used to write a report of nulls)."""
    code = main(ARGS + ["--scale", "1/64", "--crop", "8", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "covers no pixel" in err[0] and "--scale" in err[0]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_render_check_of_the_truth_at_quarter_scale_is_within_3_percent(tmp_path):
    """Issue 21's bound: the truth at dense angles (each texel the mean of 4 x 4 points, cast
    shadows) rendered with parallax reproduces the photo of the true sample within 3 % at a
    45 deg view, 1/4 scale, 16 spp, 5-pixel blocks (corduroy, the deepest relief: measured
    0.0163 against a noise floor of 0.0088; docs/experiments/btf_render.md). Slow: about 3 min."""
    args = ["render-check", "scenes/default.yaml", "--truth-dense", "16", "--elevations", "45", "--shot", "0",
            "--sample", "1", "--scale", "1/4", "--spp", "16", "--parallax", "--no-progress", "--out", str(tmp_path)]
    assert main(args) == 0
    res = json.loads((tmp_path / "render_check.json").read_text())
    (c,) = res["configurations"]
    assert res["block_pixels"] == 5 and c["pixels"] > 2000
    assert c["rel_rms"] < 0.03, c
