"""rigtwin render-check: the closed loop from a captured (here: the truth's) BTF back to the photo."""
import json

from rigtwin.cli import main

# the twin's truth at dense angles around the photo as the btf material, against the twin's photo
# of the true sample: 1/16 scale, 4 spp (about 140 sample pixels at 45 deg)
ARGS = ["render-check", "scenes/default.yaml", "--truth-dense", "6", "--elevations", "45", "--shot", "0",
        "--spp", "4", "--no-progress"]


def test_render_check_of_the_truth_is_within_the_render_noise(tmp_path):
    """Rendered through the btf material, the truth's own BTF differs from the photo of the true
    sample by less than two photos of the true sample with different seeds do (measured 0.246
    against 0.370): a wrong lookup (angles, texels, units) would put it far above."""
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
