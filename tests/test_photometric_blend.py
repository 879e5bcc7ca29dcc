"""No cliff at the residual gate (issue 38, item 1): a window's refined heights are the stereo's
plus ``normal_weight(residual)`` of what the fusion adds, so its height error changes continuously
with its residual (pipeline.photometric.refine_btf_height, normal_weight). Synthetic windows of
one known relief whose shading carries a sheen of controlled amplitude (the fit's residual
follows it, 2.7 % to 9.5 %), the stereo a flattened copy of the truth; no rendering."""
import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.btf_io import write_exr
from pipeline.grid import TexelGrid
from pipeline.photometric import PS_DEFAULTS, normal_weight, refine_btf_height
from twin.errors import RigTwinError


def _dir(el_deg, az_deg):
    e, a = math.radians(el_deg), math.radians(az_deg)
    return np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])


# the lights and views of tests/test_pipeline_photometric.py: every configuration passes the rules
LIGHTS = [_dir(e, a) for e, a in [(70, 0), (55, 70), (60, 150), (45, 220), (50, 300), (35, 30), (40, 120), (65, 260)]]
VIEWS = [_dir(50, a + 30) for a in (0, 70, 150, 220, 300, 30, 120, 260)]
NY, NX = 48, 40
# sheen amplitudes: 0.2 and 0.8 the limits (residual 2.7 % and 9.5 %), 0.37-0.58 by 0.0075 the
# sweep across the band, residual 4.8 % to 7.3 % in steps of 0.08-0.1 %
AMPS = [0.2] + [0.37 + 0.0075 * i for i in range(29)] + [0.8]


def _relief():
    r, c = np.mgrid[0:NY, 0:NX].astype(float)
    h = 1.5 * np.sin(2 * np.pi * c / 12.0) * np.cos(2 * np.pi * r / 18.0)
    n = np.stack([-np.gradient(h, axis=1), -np.gradient(h, axis=0), np.ones_like(h)], -1)
    return h, n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """One BTF of len(AMPS) windows side by side, window i's shading ``rho/pi max(n.l, 0) (1 + a_i
    (n.h)^8)`` (a sheen following the half vector: every observation off by a different amount,
    nothing for the trimming to remove), its stereo heights 0.4 x the truth. Refined three ways:
    the defaults (the blend), residual_band_factor 1 (the former hard gate at 6 %) and a gate no
    window reaches (the fused heights at full weight)."""
    d = tmp_path_factory.mktemp("blend")
    h, n = _relief()
    lamb = np.stack([np.clip(n @ l, 0, None) * 0.5 / np.pi for l in LIGHTS])
    (d / "textures").mkdir()
    recs = []
    for k, (l, v) in enumerate(zip(LIGHTS, VIEWS)):
        hv = (l + v) / np.linalg.norm(l + v)
        tex = np.concatenate([lamb[k] * (1 + a * (n @ hv) ** 8) for a in AMPS], axis=1).astype(np.float32)
        write_exr(d / "textures" / f"c{k}.exr", np.repeat(tex[..., None], 3, -1))
        recs.append({"id": k, "name": f"c{k}", "light_dir": l.tolist(), "view_dir": v.tolist()})
    K = len(AMPS)
    grid = TexelGrid(0.0, 0.0, 1e-4, K * NX, NY, tuple((0, NY, i * NX, (i + 1) * NX) for i in range(K)))
    h0 = np.tile(0.4 * h, (1, K)).astype(np.float32)
    man = {"configurations": recs}
    blend, info = refine_btf_height(d, man, h0, grid)
    old, info_old = refine_btf_height(d, man, h0, grid, residual_band_factor=1.0)
    full, _ = refine_btf_height(d, man, h0, grid, max_residual_rel=10.0)
    # the stereo kept every other window's relief: those at full weight whatever their residual
    kept_flags = [i % 2 == 0 for i in range(K)]
    kept, info_kept = refine_btf_height(d, man, h0, grid, relief_kept=kept_flags)
    win = [np.s_[:, i * NX:(i + 1) * NX] for i in range(K)]

    def rms(x):
        return [float(np.sqrt(np.mean((x[w] - h) ** 2))) for w in win]
    return {"h": h, "h0": h0, "blend": blend, "old": old, "full": full, "win": win, "info": info,
            "info_old": info_old, "resid": np.array([w["residual_rel_median"] for w in info["windows"]]),
            "weight": np.array([w["normal_weight"] for w in info["windows"]]),
            "e_blend": np.array(rms(blend)), "e_old": np.array(rms(old)), "e_full": np.array(rms(full)),
            "e_stereo": rms(h0)[0], "kept": kept, "kept_flags": kept_flags, "info_kept": info_kept}


def test_the_weight_is_continuous_monotone_and_spans_the_measured_band():
    m, f = PS_DEFAULTS["max_residual_rel"], PS_DEFAULTS["residual_band_factor"]
    # the band's ends are the figures it is set from: corduroy 0.047 (refined), shantung 0.077 (worse refined)
    assert m / f == pytest.approx(0.047, abs=5e-4) and m * f == pytest.approx(0.077, abs=5e-4)
    r = np.linspace(0.0, 0.12, 12001)
    w = np.array([normal_weight(x) for x in r])
    assert w[r <= m / f].min() == 1.0 and w[r >= m * f].max() == 0.0
    assert np.all(np.diff(w) <= 0) and normal_weight(m) == pytest.approx(0.5, abs=1e-12)
    # the docstring's slope bound, 1.5 / (r log f^2), against finite differences (1e-5 steps)
    mid = 0.5 * (r[1:] + r[:-1])
    assert np.all(np.abs(np.diff(w)) / 1e-5 <= 1.5 / (mid * math.log(f * f)) * (1 + 1e-3))
    # f = 1: the former gate (refined up to m, stereo above)
    assert normal_weight(m, m, 1.0) == 1.0 and normal_weight(m + 1e-9, m, 1.0) == 0.0
    with pytest.raises(RigTwinError, match="residual_band_factor"):
        normal_weight(0.05, m, 0.9)


def test_the_sweep_spans_the_old_gate_in_steps_under_a_tenth_of_a_percent(sweep):
    r = sweep["resid"][1:-1]
    assert np.all(np.diff(sweep["resid"]) > 0)  # the residual follows the sheen's amplitude
    assert r[0] < 0.05 and r[-1] > 0.07 and np.diff(r).max() < 0.001
    assert np.all(sweep["e_full"] < sweep["e_stereo"])  # on this relief the normals help throughout
    # every window records its weight, the rule is stated once
    assert "smoothstep" in sweep["info"]["normal_weight_rule"]
    assert np.array_equal(sweep["weight"], [normal_weight(x) for x in sweep["resid"]])


def test_the_heights_are_the_stereo_plus_the_weight_of_the_fusion(sweep):
    for w, wgt in zip(sweep["win"], sweep["weight"]):
        hs, hf = sweep["h0"][w].astype(float), sweep["full"][w].astype(float)
        # float32 heights of order 1.5: 1e-6 is a few of their ulps
        assert np.abs(sweep["blend"][w] - (hs + wgt * (hf - hs))).max() < 1e-6


def test_the_limits_are_the_old_refined_heights_and_the_stereo(sweep):
    lo, hi = sweep["win"][0], sweep["win"][-1]
    assert sweep["weight"][0] == 1.0 and np.array_equal(sweep["blend"][lo], sweep["old"][lo])
    assert np.array_equal(sweep["blend"][lo], sweep["full"][lo])
    assert sweep["weight"][-1] == 0.0 and np.array_equal(sweep["blend"][hi], sweep["h0"][hi])
    assert "stereo kept" in sweep["info"]["windows"][-1]["reason"]
    assert "reason" not in sweep["info"]["windows"][0]


def test_the_height_error_has_no_cliff_where_the_old_gate_jumped(sweep):
    """Between two windows of residuals r1 < r2 the error moves by at most
    |w(r2) - w(r1)| RMS(F1 - S) + w(r2) RMS(F2 - F1) (triangle inequality on the heights
    S + w (F - S)), and |w(r2) - w(r1)| <= 1.5 log(r2 / r1) / log(f^2) (normal_weight's slope
    bound): the bound below, the fused heights' own change F2 - F1 measured. The old gate's step
    at 6 % is the whole difference between the refined and the stereo errors."""
    f = PS_DEFAULTS["residual_band_factor"]
    r, e, eo = sweep["resid"], sweep["e_blend"], sweep["e_old"]
    S = sweep["h0"]
    steps, bounds = [], []
    for i in range(1, len(r) - 2):
        a, b = sweep["win"][i], sweep["win"][i + 1]
        F1, F2 = sweep["full"][a].astype(float), sweep["full"][b].astype(float)
        d_fs = float(np.sqrt(np.mean((F1 - S[a]) ** 2)))
        d_ff = float(np.sqrt(np.mean((F2 - F1) ** 2)))
        bounds.append(1.5 * math.log(r[i + 1] / r[i]) / math.log(f * f) * d_fs + d_ff + 1e-6)
        steps.append(abs(e[i + 1] - e[i]))
    steps, bounds = np.array(steps), np.array(bounds)
    assert np.all(steps <= bounds)
    # the old gate: one step carries the jump from the refined to the stereo error
    jump = np.abs(np.diff(eo[1:-1]))
    k = int(np.argmax(jump))
    assert r[1 + k] <= 0.060 < r[2 + k]
    assert jump[k] == pytest.approx(sweep["e_stereo"] - eo[1 + k], abs=1e-6)
    assert jump[k] > 5 * bounds.max() and jump[k] > 10 * steps.max()
    # across the band the blend's error runs from the fused error to the stereo's: its first and
    # last windows of the sweep (weights 0.99 and 0.04) within a tenth of the way from their ends
    ef, es = sweep["e_full"], sweep["e_stereo"]
    assert abs(e[1] - ef[1]) < 0.1 * (es - ef[1]) and es - e[-2] < 0.1 * (es - ef[-2])


def test_a_kept_relief_is_fused_at_full_weight(sweep):
    """Windows whose relief the stereo kept get the normals at weight 1 (the fused heights exactly),
    the others the residual's weight, as without the flags."""
    for i, (w, flag) in enumerate(zip(sweep["win"], sweep["kept_flags"])):
        rec = sweep["info_kept"]["windows"][i]
        if flag:
            assert rec["normal_weight"] == 1.0 and "kept" in rec["weight_rule"]
            np.testing.assert_array_equal(sweep["kept"][w], sweep["full"][w])
        else:
            assert rec["normal_weight"] == sweep["weight"][i] and "weight_rule" not in rec
            np.testing.assert_array_equal(sweep["kept"][w], sweep["blend"][w])
    with pytest.raises(RigTwinError, match="relief_kept has 1 entries"):
        refine_btf_height(Path("."), {"configurations": []}, sweep["h0"], TexelGrid(0.0, 0.0, 1e-4, 8, 8, ((0, 4, 0, 4), (4, 8, 4, 8))),
                          relief_kept=[True])
