"""Sensor model: hand-checked levels, noise statistics against the model, photon transfer,
saturation, black frames, determinism, bad input.

Statistical tolerances: every comparison is a z-test at a family-wise false-alarm rate of 1e-3
(Bonferroni over the comparisons of one test), using the sampling distribution of the statistic:
the sample mean's standard error sqrt(var / n), and the sample variance's
var * sqrt(2 / (n - 1) + kurtosis / n) with the model's excess kurtosis (Poisson electrons
plus uniform rounding). The seed is fixed, so a pass is reproducible; a failure means the shots
disagree with expected_dn / variance_dn beyond sampling noise.
"""
import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from twin.errors import RigTwinError
from twin.simulator.sensor import REFERENCE_LED_IRRADIANCE, XYZ_FROM_REC709, SensorModel

ALPHA = 1e-3
SHAPE = (64, 96)
SPECTRALON = 0.99 / math.pi * math.cos(math.radians(3.0)) * REFERENCE_LED_IRRADIANCE  # W m^-2 sr^-1


def z_crit(m: int) -> float:
    """Two-sided critical z for m comparisons at family-wise rate ALPHA."""
    return stats.norm.ppf(1 - ALPHA / (2 * m))


def flat(level, shape=SHAPE):
    return np.full(shape + (3,), float(level))


def channel_stats(model, shots, ch):
    """Pooled sample mean, variance and count of the CFA pixels of channel ch over shots."""
    mask = model.cfa_channels(shots.shape[1:]) == ch
    x = shots[:, mask].astype(float).ravel()
    return x.mean(), x.var(ddof=1), x.size


def var_se(model, e_mean, iso, n):
    """Standard error of a sample variance of n model pixels with mean electrons e_mean."""
    g = model.gain(iso)
    var = e_mean / g ** 2 + model.read_noise_dn(iso) ** 2 + 1 / 12
    kurt = (e_mean / g ** 4 - 1 / 120) / var ** 2  # 4th cumulants: Poisson / g^4, rounding -1/120
    return var * math.sqrt(2 / (n - 1) + kurt / n)


@pytest.fixture(scope="module")
def model(rig):
    return SensorModel.from_rig(rig)


def test_from_rig_and_scale(rig, model):
    assert (model.width_px, model.height_px) == (8688, 5792)
    assert model.pixel_pitch == pytest.approx(4.14e-6)
    assert (model.cfa, model.bit_depth, model.white_level) == ("RGGB", 14, 15510)
    assert model.black_level == rig.camera.black_level
    s8 = SensorModel.from_rig(rig, iso=400, scale=1 / 8)
    assert (s8.width_px, s8.height_px, s8.iso) == (1086, 724, 400.0)
    assert s8.pixel_pitch == pytest.approx(8 * 4.14e-6)
    assert s8.gain(100) == pytest.approx(64 * model.gain(100))
    assert s8.read_noise_dn(100) == pytest.approx(model.read_noise_dn(100) / 8)
    # a binned pixel keeps the raw levels: the same radiance gives the same expected DN
    rad = flat(SPECTRALON, (4, 4))
    np.testing.assert_allclose(s8.expected_dn(rad, 0.25, 100), model.expected_dn(rad, 0.25, 100), rtol=1e-12)
    assert SensorModel.from_rig(rig, scale=1 / 3).height_px == round(5792 / 3)


def test_spectralon_levels_hand_checked(model):
    """Green pixel, Spectralon under the reference LED, 1 s, ISO 100, written out step by step."""
    L = SPECTRALON
    n_work = 22 * (1 + 4.14 / 37)
    e_sensor = math.pi * 0.9 * L / (4 * n_work ** 2)  # W m^-2 (y-bar-weighted) on the sensor
    power = e_sensor * (4.14e-6) ** 2  # W on one pixel
    photons = power * 555e-9 / (6.62607015e-34 * 299792458.0)  # photons/s
    green_response = 1.0766677  # (dcraw matrix @ D65 white XYZ)[G]
    electrons = 0.5 * photons * green_response * 1.0
    dn = 2047 + electrons / (29700 / (15510 - 2047))
    got = model.expected_dn(flat(L, (2, 2)), 1.0)
    assert got[0, 1] == pytest.approx(dn, abs=0.05)
    assert got[0, 1] == pytest.approx(10735.3, abs=0.1)  # docs/sensor.md
    assert got[0, 0] == pytest.approx(5557.1, abs=0.1)  # red
    assert got[1, 1] == pytest.approx(7792.7, abs=0.1)  # blue
    assert got[1, 0] == got[0, 1]


def test_default_bracket_saturates_only_the_long_shots(rig, model):
    """With the radiometric scale assumption the Spectralon is measurable up to 1 s and clips
    at 15 s in every channel."""
    rad = flat(SPECTRALON, (2, 2))
    for t in rig.protocol.exposure_stack_s:
        mu = model.expected_dn(rad, t)
        sd = np.sqrt(model.variance_dn(rad, t))
        if t <= 1.0:
            assert (mu + 6 * sd < model.white_level).all(), t
    assert (model.expected_dn(rad, 15.0) == model.white_level).all()


def test_colour_response(model):
    grey = flat(0.3, (2, 2))
    e = model.expected_electrons(grey, 1.0)
    rgb = np.array([e[0, 0], e[0, 1], e[1, 1]])
    np.testing.assert_allclose(rgb / rgb.max(), model.as_shot_neutral, rtol=1e-12)
    # a camera, not sRGB: white gives unequal raw channels (red about 0.40 of green)
    assert model.as_shot_neutral == pytest.approx([0.404, 1.0, 0.661], abs=1e-3)
    # XYZ input equals the same radiance given in Rec.709
    rng = np.random.default_rng(5)
    rad = rng.uniform(0, 1.0, (6, 8, 3))
    xyz_model = dataclasses.replace(model, primaries="xyz")
    np.testing.assert_allclose(xyz_model.expected_dn(rad @ XYZ_FROM_REC709.T, 0.5),
                               model.expected_dn(rad, 0.5), rtol=1e-12)
    # a pure Rec.709 red excites the red pixels most
    red = np.zeros((2, 2, 3))
    red[..., 0] = 1.0
    e = model.expected_electrons(red, 1.0)
    assert e[0, 0] > e[0, 1] > e[1, 1] > 0


@pytest.mark.parametrize("iso,scale", [(100, 1.0), (800, 1.0), (100, 0.125)])
def test_flat_field_mean_and_variance(rig, rng, iso, scale):
    m = SensorModel.from_rig(rig, scale=scale)
    levels = [(SPECTRALON, 0.0625), (SPECTRALON, 1.0 * 100 / iso), (0.1 * SPECTRALON, 0.25)]
    k_shots = 40
    z = z_crit(2 * 3 * len(levels))
    for level, t in levels:
        rad = flat(level)
        shots = m.shoot_stack(rad, [t] * k_shots, iso, rng)
        mu = m.expected_dn(rad, t, iso)
        var = m.variance_dn(rad, t, iso)
        e_mean = m.expected_electrons(rad, t)
        for ch, (y, x) in zip(range(3), [(0, 0), (0, 1), (1, 1)]):
            mean, s2, n = channel_stats(m, shots, ch)
            assert abs(mean - mu[y, x]) < z * math.sqrt(var[y, x] / n), (level, t, ch, mean, mu[y, x])
            assert abs(s2 - var[y, x]) < z * var_se(m, e_mean[y, x], iso, n), (level, t, ch, s2, var[y, x])


@pytest.mark.parametrize("iso,scale", [(100, 1.0), (1600, 1.0), (100, 0.125)])
def test_photon_transfer_slope_is_inverse_gain(rig, rng, iso, scale):
    """Variance against mean over exposure levels is a line of slope 1/gain (DN per e-)."""
    m = SensorModel.from_rig(rig, scale=scale)
    rad = flat(SPECTRALON)
    t_full = 1.55 * 100 / iso  # about the saturating exposure of the green pixels
    means, variances, ses = [], [], []
    for frac in np.linspace(0.05, 0.85, 9):
        t = frac * t_full
        shots = m.shoot_stack(rad, [t] * 20, iso, rng)
        mean, s2, n = channel_stats(m, shots, 1)
        means.append(mean)
        variances.append(s2)
        ses.append(var_se(m, m.expected_electrons(rad, t)[0, 1], iso, n))
    (slope, _), cov = np.polyfit(means, variances, 1, w=1 / np.array(ses), cov="unscaled")
    se = math.sqrt(cov[0, 0])
    assert se < 0.01 * slope  # the test has the power to see a 1 % gain error
    assert abs(slope - 1 / m.gain(iso)) < z_crit(1) * se, (slope, 1 / m.gain(iso), se)


@pytest.mark.parametrize("iso", [100, 800])
def test_saturation_clips_at_white_level(model, rng, iso):
    w = model.white_level
    over = flat(3 * SPECTRALON)  # 3x the radiance that saturates at 1.55 s
    shot = model.shoot(over, 2.0, iso, rng)
    assert (shot == w).all()
    assert (model.expected_dn(over, 2.0, iso) == w).all()
    # a ramp through saturation: nothing above the white level, everything well above it at it
    ramp = np.linspace(0, 3 * SPECTRALON, SHAPE[1])[None, :, None] * np.ones(SHAPE + (3,))
    t = 2.0 * 100 / iso
    shot = model.shoot(ramp, t, iso, rng)
    mu = model.black_level + model.expected_electrons(ramp, t) / model.gain(iso)
    sd = np.sqrt(model.variance_dn(ramp, t, iso))
    assert shot.max() == w
    assert (shot[mu - 6 * sd > w] == w).all()
    assert (shot[mu + 6 * sd < w] < w).all()


def test_black_frame(model, rng):
    dark = np.zeros(SHAPE + (3,))
    shots = model.shoot_stack(dark, [1.0] * 20, 100, rng).astype(float)
    n = shots.size
    var = model.read_noise_dn(100) ** 2 + 1 / 12
    z = z_crit(3)
    assert abs(shots.mean() - model.black_level) < z * math.sqrt(var / n)
    assert abs(shots.var(ddof=1) - var) < z * var_se(model, 0.0, 100, n)
    assert (model.expected_dn(dark, 1.0) == model.black_level).all()
    # with no black offset the negative half of the read noise clips at 0 (no uint16 wrap-round)
    m0 = dataclasses.replace(model, black_level=0)
    shots = m0.shoot_stack(dark, [1.0] * 5, 100, rng)
    sigma = m0.read_noise_dn(100)
    assert shots.min() == 0 and shots.max() < 10 * sigma
    p0 = stats.norm.cdf(0.5 / sigma)  # P(round(N(0, sigma)) <= 0)
    frac = (shots == 0).mean()
    assert abs(frac - p0) < z * math.sqrt(p0 * (1 - p0) / shots.size)


def test_dark_current(model, rng):
    m = dataclasses.replace(model, dark_current_e_s=2.0)
    dark = np.zeros(SHAPE + (3,))
    t = 15.0
    assert m.expected_dn(dark, t)[0, 0] == pytest.approx(m.black_level + 30.0 / m.gain())
    shots = m.shoot_stack(dark, [t] * 10, 100, rng).astype(float)
    var = m.variance_dn(dark, t)[0, 0]
    assert abs(shots.mean() - m.expected_dn(dark, t)[0, 0]) < z_crit(1) * math.sqrt(var / shots.size)


def test_determinism(model):
    rad = np.random.default_rng(1).uniform(0, 2 * SPECTRALON, SHAPE + (3,))
    a = model.shoot_stack(rad, [0.25, 1.0, 4.0], 100, np.random.default_rng(7))
    b = model.shoot_stack(rad, [0.25, 1.0, 4.0], 100, np.random.default_rng(7))
    assert a.dtype == np.uint16 and a.shape == (3,) + SHAPE
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(7)  # a stack draws exactly as its shots one after the other
    np.testing.assert_array_equal(a, np.stack([model.shoot(rad, t, 100, rng) for t in (0.25, 1.0, 4.0)]))
    c = model.shoot_stack(rad, [0.25, 1.0, 4.0], 100, np.random.default_rng(8))
    assert not np.array_equal(a, c)


def test_bad_input(rig, model, rng):
    good = flat(SPECTRALON)
    nan = good.copy()
    nan[3, 4, 1] = np.nan
    cases = [
        (lambda: model.shoot(nan, 1.0, 100, rng), "non-finite"),
        (lambda: model.shoot(good * np.inf, 1.0, 100, rng), "non-finite"),
        (lambda: model.shoot(good[..., :2], 1.0, 100, rng), r"\(H, W, 3\)"),
        (lambda: model.shoot(good, -1.0, 100, rng), "exposure_s"),
        (lambda: model.shoot(good, 0.0, 100, rng), "exposure_s"),
        (lambda: model.shoot(good, float("nan"), 100, rng), "exposure_s"),
        (lambda: model.shoot_stack(good, [1.0, -0.5], 100, rng), "exposure_s"),
        (lambda: model.shoot(good, 1.0, 50, rng), "iso"),
        (lambda: model.shoot(good, 1.0, 100, 42), "numpy.random.Generator"),
        (lambda: model.expected_dn(nan, 1.0), "non-finite"),
        (lambda: SensorModel.from_rig(rig, scale=0), "scale"),
        (lambda: SensorModel.from_rig(rig, scale=float("nan")), "scale"),
        (lambda: dataclasses.replace(model, cfa="RGBW"), "cfa"),
        (lambda: dataclasses.replace(model, read_noise_e=-1.0), "read_noise_e"),
        (lambda: dataclasses.replace(model, primaries="srgb"), "primaries"),
    ]
    for call, msg in cases:
        with pytest.raises(RigTwinError, match=msg):
            call()


def test_iso_12232_saturation_speed(model):
    """Independent check of the radiometric chain: the focal-plane exposure that saturates the
    green pixels at the ISO 100 setting gives an ISO 12232 saturation speed 78 / H_sat near 100."""
    lum = 100.0  # cd m^-2, D65 white
    rad = flat(lum / 683.0, (2, 2))  # y-bar-weighted radiance, W m^-2 sr^-1
    rate = model.expected_electrons(rad, 1.0)[0, 1]  # green e-/s
    t_sat = (model.white_level - model.black_level) * model.gain(100) / rate
    n_work = model.f_number * (1 + model.magnification)
    h_sat = math.pi * model.lens_transmission * lum / (4 * n_work ** 2) * t_sat  # lux s
    assert 78.0 / h_sat == pytest.approx(100.0, rel=0.05)
