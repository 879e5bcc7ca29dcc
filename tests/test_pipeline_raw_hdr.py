"""Pipeline stages 1-2: raw input (rawpy round trip of the twin's DNGs), demosaicing, and the HDR
merge checked statistically against the sensor model (mean against expected DN, variance
against the empirical variance across seeds), with saturated, black and high-ISO extremes."""
import numpy as np
import pytest

from pipeline.hdr import estimate_noise, merge_stack, noise_from_datasheet, snr_gain_db
from twin.planner.physical import load_physical


def noise_from_rig(rig, iso, scale):
    """The datasheet noise model for a twin image at ``scale`` (its width from the scale)."""
    return noise_from_datasheet(rig, load_physical(), iso, round(rig.camera.width_px * scale))
from pipeline.raw import RawImage, demosaic, read_raw, read_stack, stack_paths
from twin.simulator.dng import write_dng
from twin.errors import RigTwinError
from twin.simulator.sensor import SensorModel


def _raws(sensor, stack, times, iso):
    """RawImages straight from shoot_stack output (what read_raw gives for a twin DNG)."""
    return [RawImage(cfa=x.astype(np.float32) - sensor.black_level, white=float(sensor.white_level - sensor.black_level),
                     pattern=sensor.cfa, exposure_s=float(t), iso=float(iso), saturated=x >= sensor.white_level)
            for x, t in zip(stack, times)]


def _flat(levels, rows):
    return np.broadcast_to(np.asarray(levels, float)[None, :, None], (rows, len(levels), 3)).copy()


# ---- raw input -------------------------------------------------------------------------------

def test_read_raw_round_trip_dng(tmp_path, rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 64)
    rad = _flat(np.geomspace(0.01, 50, sensor.width_px), sensor.height_px)
    shot = sensor.shoot(rad, 0.5, 200, rng)
    path = write_dng(tmp_path / "c0001_primary_0.dng", shot, sensor, exposure_s=0.5, iso=200,
                     meta={"configuration_id": 1, "joints": [0, 1, 2, 3], "true_pose": {"camera": "secret"}})
    r = read_raw(path)
    assert np.array_equal(r.cfa, shot.astype(np.float32) - sensor.black_level)  # bit-exact through rawpy
    assert r.cfa.dtype == np.float32 and r.pattern == "RGGB"
    assert r.white == sensor.white_level - sensor.black_level and r.white_level == sensor.white_level
    assert r.black_levels == (sensor.black_level,) * 4
    assert (r.exposure_s, r.iso) == (0.5, 200.0)
    assert np.array_equal(r.saturated, shot >= sensor.white_level) and r.saturated.any()
    assert "true_pose" not in r.sidecar and r.sidecar["joints"] == [0, 1, 2, 3]


def test_read_raw_without_sidecar_reads_metadata(tmp_path, rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 64)
    shot = sensor.shoot(_flat(np.full(sensor.width_px, 0.3), sensor.height_px), 0.25, 400, rng)
    path = write_dng(tmp_path / "x.dng", shot, sensor, exposure_s=0.25, iso=400)
    path.with_suffix(".json").unlink()
    r = read_raw(path)
    assert r.sidecar == {} and r.exposure_s == pytest.approx(0.25) and r.iso == 400.0  # LibRaw shutter, EXIF ISO


def test_read_raw_bad_file_names_it(tmp_path):
    bad = tmp_path / "broken.dng"
    bad.write_text("not a raw file")
    with pytest.raises(RigTwinError, match="broken.dng"):
        read_raw(bad)
    with pytest.raises(RigTwinError, match="no such raw file"):
        read_raw(tmp_path / "missing.cr2")


def test_stack_paths_order_and_read_stack(tmp_path, rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 64)
    rad = _flat(np.full(sensor.width_px, 0.3), sensor.height_px)
    for k in (0, 1, 2, 10):
        write_dng(tmp_path / f"s_{k}.dng", sensor.shoot(rad, 0.1 * (k + 1), 100, rng), sensor, exposure_s=0.1 * (k + 1))
    paths = stack_paths(tmp_path, "s")
    assert [p.name for p in paths] == ["s_0.dng", "s_1.dng", "s_2.dng", "s_10.dng"]  # numeric, not lexical
    assert [r.exposure_s for r in read_stack(paths)] == pytest.approx([0.1, 0.2, 0.3, 1.1])
    with pytest.raises(RigTwinError, match="no shots"):
        stack_paths(tmp_path, "missing")


# ---- demosaic --------------------------------------------------------------------------------

@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG"])
def test_demosaic_constant_colour(pattern):
    h, w, col = 12, 16, (100.0, 250.0, 40.0)
    cfa = np.empty((h, w), np.float32)
    for i, c in enumerate(pattern):
        cfa[i // 2::2, i % 2::2] = col["RGB".index(c)]
    for method in ("bilinear", "superpixel"):
        out = demosaic(cfa, pattern, method)
        assert np.allclose(out, col, rtol=1e-6), method  # normalised convolution: exact on flat fields
    ea = demosaic(cfa, pattern, "opencv_ea")[2:-2, 2:-2]
    assert np.allclose(ea, col, rtol=2e-4)  # 16-bit quantisation of the 250 maximum: 250 / 65535 relative


def test_demosaic_bilinear_ramp_and_nan():
    yy, xx = np.mgrid[0:20, 0:24].astype(np.float32)
    cfa = 3 * xx + 2 * yy + 10  # one linear ramp seen by every channel
    out = demosaic(cfa, "RGGB")
    assert np.allclose(out[1:-1, 1:-1], cfa[1:-1, 1:-1, None], atol=1e-4)  # bilinear is exact on linear ramps
    cfa2 = cfa.copy()
    cfa2[8, 8] = np.nan  # a missing R sample: interpolated from the other R sites
    out2 = demosaic(cfa2, "RGGB")
    assert np.isfinite(out2).all()
    assert out2[8, 8, 0] == pytest.approx(cfa[8, 8], abs=1e-3)
    with pytest.raises(RigTwinError, match="method"):
        demosaic(cfa, "RGGB", "magic")
    with pytest.raises(RigTwinError, match="pattern"):
        demosaic(cfa, "RGBG")


# ---- HDR merge: statistics -------------------------------------------------------------------

@pytest.mark.parametrize("scale, iso", [(1 / 8, 100), (1 / 8, 6400), (1.0, 100)])
def test_merge_mean_and_variance_match_the_sensor(rig, scale, iso):
    """Flat columns from 1e-4 to 5 W m^-2 sr^-1 (ISO 100; divided by ISO/100 so the same raw
    levels are reached): black in the short shots, clipped in the long ones. 48 seeds."""
    sensor = SensorModel.from_rig(rig, iso=iso, scale=scale)
    noise = noise_from_rig(rig, iso, scale)
    times = rig.protocol.exposure_stack_s
    rows, n_seeds = 128, 48
    rad = _flat(np.geomspace(1e-4, 5, 12) * 100 / iso, rows)
    vals, vars_ = [], []
    for seed in range(n_seeds):
        stack = sensor.shoot_stack(rad, times, iso, np.random.default_rng([seed, 5]))
        h = merge_stack(_raws(sensor, stack, times, iso), noise)
        vals.append(h.value)
        vars_.append(h.variance)
    v, mv = np.array(vals, float), np.array(vars_, float)
    assert not h.saturated.any() and np.isfinite(mv).all()
    expected = sensor.electron_rate(rad) / sensor.gain(iso)  # DN/s, no clipping
    ch = sensor.cfa_channels(rad.shape[:2])
    for j in range(rad.shape[1]):
        for c in (0, 1, 2):
            sel = ch[:, j] == c
            if not sel.any():
                continue  # a column holds two of the three channels
            x, e = v[:, sel, j], expected[sel, j].mean()
            emp_var = x.var(0, ddof=1).mean()
            sd_pixel = np.sqrt(emp_var)
            se = sd_pixel / np.sqrt(x.size)
            white = sensor.white_level - sensor.black_level
            near_clip = any(abs(e * t - white) < 0.02 * white for t in times)
            # mean: 4 standard errors (family of 24 cells) plus 0.1 sd of one pixel: the weights
            # depend on the data through the running estimate (measured bias <= 0.06 sd, darkest
            # cells); near the clip level the in/out decision on a shot rests on that estimate
            # (measured 0.4 sd = 3.7e-4 relative at scale 1/8, where one pixel's sd is 1e-3)
            tol = 4 * se + (0.5 if near_clip else 0.1) * sd_pixel
            assert abs(x.mean() - e) < tol, (j, c, x.mean(), e)
            # variance: the merged variance 1/sum(w) against the empirical one; the pooled estimate
            # of the empirical variance has relative sd sqrt(2 / 47 / n_px) <= 3.7 % (G: 2.6 %), so
            # 4 sd plus 5 % measured model deviation (darkest cell); near the clip level the shot
            # is in or out from seed to seed, which 1/sum(w) of one draw does not see (measured 1.29)
            tol = 4 * np.sqrt(2 / (n_seeds - 1) / sel.sum()) + (0.35 if near_clip else 0.05)
            assert mv[:, sel, j].mean() / emp_var == pytest.approx(1, abs=tol), (j, c)


def test_merge_saturated_and_black_pixels(rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 8)
    noise = noise_from_rig(rig, 100, 1 / 8)
    times = rig.protocol.exposure_stack_s
    rad = _flat([0.0, 0.0, 0.5, 1e5, 1e5], 64)  # black, black, mid, clipped even at 1/250 s
    stack = sensor.shoot_stack(rad, times, 100, rng)
    h = merge_stack(_raws(sensor, stack, times, 100), noise)
    assert h.saturated[:, 3:].all() and not h.saturated[:, :3].any() and h.n_saturated == 128
    white = sensor.white_level - sensor.black_level
    assert np.allclose(h.value[:, 3:], white / min(times))  # lower bound: the clip level at the shortest shot
    assert np.isinf(h.variance[:, 3:]).all() and (h.n_used[:, 3:] == 0).all()
    black = h.value[:, :2]
    # zero radiance: the estimate stays unbiased (mean within 4 SE of 0) with the read-noise variance
    # of the whole bracket, 1 / sum(t^2 / r^2) (all 7 shots used)
    r2 = noise.read_variance_dn2
    # (a noisy positive running estimate adds a small shot-noise term to some weights: median
    # within 2 %, every pixel within 10 %)
    ratio = h.variance[:, :2] * sum(t * t / r2 for t in times)
    assert np.median(ratio) == pytest.approx(1, abs=0.02) and np.all(np.abs(ratio - 1) < 0.1)
    assert abs(black.mean()) < 4 * np.sqrt(h.variance[0, 0] / black.size)
    assert h.black[:, :2].mean() > 0.5 and not h.black[:, 2].any()  # |value| < 1 sd: 68 % of black pixels
    z = merge_stack(_raws(sensor, stack, times, 100), noise, black="zero")
    assert (z.value[z.black] == 0).all() and np.isinf(z.variance[z.black]).all()


def test_debevec_alternative(rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 8)
    noise = noise_from_rig(rig, 100, 1 / 8)
    times = rig.protocol.exposure_stack_s
    rad = _flat(np.geomspace(0.05, 2, 6), 64)
    raws = _raws(sensor, sensor.shoot_stack(rad, times, 100, rng), times, 100)
    g, d = merge_stack(raws, noise), merge_stack(raws, noise, method="debevec_1997")
    assert d.method == "debevec_1997" and g.method == "granados_2010"
    # mid-tones: both estimate the same radiance (relative sd of one pixel there < 0.3 %)
    assert np.allclose(d.value, g.value, rtol=0.01)
    # the noise-optimal weights give the smaller variance
    assert np.median(d.variance / g.variance) > 1.0


def test_streaming_from_files_equals_in_memory(tmp_path, rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 64)
    times = [1.0, 0.0625, 0.25, 4.0]  # any order
    rad = _flat(np.geomspace(0.01, 30, sensor.width_px), sensor.height_px)
    stack = sensor.shoot_stack(rad, times, 100, rng)
    paths = [write_dng(tmp_path / f"p_{k}.dng", s, sensor, exposure_s=t) for k, (s, t) in enumerate(zip(stack, times))]
    noise = noise_from_rig(rig, 100, 1 / 64)
    a = merge_stack(paths, noise)
    b = merge_stack(read_stack(paths), noise, chunk_rows=7)
    assert np.array_equal(a.value, b.value) and np.array_equal(a.variance, b.variance)
    assert a.exposures_s == (0.0625, 0.25, 1.0, 4.0)  # merged by increasing exposure


def test_merge_errors(rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 64)
    rad = _flat(np.full(sensor.width_px, 0.2), sensor.height_px)
    raws = _raws(sensor, sensor.shoot_stack(rad, [0.1, 0.2], 100, rng), [0.1, 0.2], 100)
    noise = noise_from_rig(rig, 100, 1 / 64)
    with pytest.raises(RigTwinError, match="empty"):
        merge_stack([], noise)
    with pytest.raises(RigTwinError, match="method"):
        merge_stack(raws, noise, method="robertson")
    raws[1].iso = 800.0
    with pytest.raises(RigTwinError, match="ISO"):
        merge_stack(raws, noise)
    merge_stack(raws, lambda iso: noise_from_rig(rig, iso, 1 / 64))  # a callable handles mixed ISO


# ---- noise model and SNR ---------------------------------------------------------------------

def test_noise_from_datasheet_matches_sensor(rig):
    """The pipeline's datasheet model (physical.yaml) and the twin's sensor agree where their
    numbers agree: the default physical description copies the sensor's documented values."""
    s = SensorModel.from_rig(rig, iso=1600, scale=0.25)
    n = noise_from_rig(rig, 1600, 0.25)  # 8688 / 4 = 2172 px: the same binning as the sensor's
    assert n.gain_e_per_dn == pytest.approx(s.gain()) and n.read_noise_dn == pytest.approx(s.read_noise_dn())
    rad = _flat([0.01], 4)
    assert np.allclose(n.variance_dn(s.expected_dn(rad, 0.5) - s.black_level), s.variance_dn(rad, 0.5))


def test_estimate_noise_photon_transfer(rig, rng):
    sensor = SensorModel.from_rig(rig, iso=100, scale=1.0)
    rad = _flat(np.full(128, 1.0), 128)
    pairs = []
    for t in (0.0, 0.002, 0.01, 0.05, 0.25, 0.9):  # a dark pair and five flat levels below the clip
        tt = max(t, 1e-4) if t else 1e-6
        a, b = sensor.shoot_stack(rad * (t > 0), [tt, tt], 100, rng)
        pairs.append(tuple(_raws(sensor, [a, b], [tt, tt], 100)))
    est = estimate_noise(pairs)
    # 16k pixels per pair: the pair variance has 1.1 % sd; with six levels gain and read noise
    # come out within a few %
    assert est.gain_e_per_dn == pytest.approx(sensor.gain(), rel=0.05)
    assert est.read_noise_dn == pytest.approx(sensor.read_noise_dn(), rel=0.05)


def test_snr_gain_db_flat_field(rig, rng):
    sensor = SensorModel.from_rig(rig, scale=1 / 8)
    noise = noise_from_rig(rig, 100, 1 / 8)
    times = rig.protocol.exposure_stack_s
    rad = _flat([0.5], 256)
    h = merge_stack(_raws(sensor, sensor.shoot_stack(rad, times, 100, rng), times, 100), noise)
    x = (sensor.electron_rate(rad) / sensor.gain())[:, 0]
    ch = sensor.cfa_channels(rad.shape[:2])[:, 0]
    region = np.zeros(h.value.shape, bool)
    region[ch == 1, 0] = True  # green pixels only: one radiance
    xg = x[ch == 1].mean()
    white = sensor.white_level - sensor.black_level
    used = [t for t in times if xg * t < white - 200]  # shots left unclipped (200 DN = many sd at 1/8)
    snr2 = [(xg * t) ** 2 / noise.variance_dn(xg * t) for t in used]
    expected = 10 * np.log10(sum(snr2) / max(snr2))
    assert snr_gain_db(None, h, noise, region) == pytest.approx(expected, abs=0.05)  # sampling noise of 1/W: < 0.01 dB
    assert snr_gain_db(times, h, noise, region) == pytest.approx(expected, abs=0.05)
