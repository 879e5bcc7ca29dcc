"""Colour maths shared by the twin's renderer and the pipeline: CIE 1931 XYZ of spectra as
Mitsuba's film normalises them, colour-science illuminants and ColorChecker spectra, and their
linear Rec.709 RGB. Generic (no rig, no scene): the pipeline may use it.
"""
from __future__ import annotations

import numpy as np

XYZ_TO_SRGB = np.array([[3.240479, -1.537150, -0.498535], [-0.969256, 1.875991, 0.041556],
                        [0.055648, -0.204043, 1.057311]])  # Mitsuba's xyz_to_srgb (linear, D65)


def _cmfs():
    import colour

    return colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]


def spectrum_xyz(wl_nm, values) -> np.ndarray:
    """XYZ of a spectrum normalised as Mitsuba's film does: Y = int L ybar / int ybar."""
    c = _cmfs()
    lam = c.wavelengths
    lam = lam[(lam >= 360) & (lam <= 830)]
    v = np.interp(lam, wl_nm, values, left=0.0, right=0.0)
    cm = c[lam]
    return (v[:, None] * cm).sum(0) / cm[:, 1].sum()


def illuminant(name: str):
    """(wavelengths nm, relative SPD scaled to Y = 1) of a colour-science illuminant."""
    import colour

    sd = colour.SDS_ILLUMINANTS[name]
    wl, v = sd.wavelengths, sd.values
    return wl, v / spectrum_xyz(wl, v)[1]


def illuminant_rgb(name: str) -> np.ndarray:
    """Linear Rec.709 RGB of an illuminant with Y = 1 (the RGB variant's emitter colour)."""
    wl, v = illuminant(name)
    return XYZ_TO_SRGB @ spectrum_xyz(wl, v)


def colorchecker_spectra(reference: str):
    """(wavelengths nm, (24, n) reflectances) in colour-science's patch order."""
    import colour

    cc = colour.SDS_COLOURCHECKERS[reference]
    sds = list(cc.values())
    return sds[0].wavelengths, np.array([sd.values for sd in sds])


def colorchecker_rgb(reference: str, light: str) -> np.ndarray:
    """(24, 3) RGB albedo of the patches under ``light`` for the RGB variant:
    rgb_c = RGB_c(R S) / RGB_c(S), so albedo x light colour = the patch's RGB under the light."""
    wl, refl = colorchecker_spectra(reference)
    lw, s = illuminant(light)
    sl = np.interp(wl, lw, s)
    white = XYZ_TO_SRGB @ spectrum_xyz(wl, sl)
    return np.array([XYZ_TO_SRGB @ spectrum_xyz(wl, r * sl) for r in refl]) / white
