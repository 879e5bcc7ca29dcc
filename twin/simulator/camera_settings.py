"""The twin camera's settings: one frozen dataclass, every default defined here once.

``rigtwin simulate`` (twin.simulator.capture.simulate) and ``rigtwin run --camera twin``
(firmware_bridge.camera.TwinCamera) render a session's shots with the same code (render_unit),
so the same settings give the same bytes; both commands' options and help read their defaults
from ``TwinCameraSettings``. Each field is checked in ``__post_init__`` with a one-line error
naming it. This module imports nothing heavy: the command-line parsers import it to build their
help (`rigtwin plan` must not load the renderer).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from fractions import Fraction
from numbers import Real

from twin.errors import RigTwinError


class CameraSettingsError(RigTwinError):
    """A twin camera setting that is unknown or out of its range."""


@dataclass(frozen=True)
class TwinCameraSettings:
    scale: float = 1 / 8
    """image scale against the 5DS R's 8688 x 5792 pixels, in (0, 1] (1/8: 1086 x 724)"""
    spp: int = 16
    """Mitsuba samples per pixel of each radiance render (>= 1)"""
    truth_supersample: int = 4
    """rays per texel side of the true reflectance (twin.simulator.render.true_reflectance): the
    texel's mean, not its centre; 4 x 4 brings a glossy sample's truth within 0.3 % of the renders'
    mean (>= 1)"""
    seed: int = 0
    """seed of every random stream of the render and the sensor noise (>= 0; streams from (seed,
    unit) alone, so the files do not depend on the order or place the units are rendered)"""
    variant: str | None = None
    """Mitsuba variant; None: CUDA, else LLVM with the libLLVM guard, else scalar
    (twin.simulator.render.choose_variant)"""
    stage_spp: tuple = ()
    """samples per pixel of some kinds of unit instead of ``spp``: ((kind, spp), ...) or a
    mapping, kind one of UNIT_KINDS (a calibration stage's kind, or "configuration"); the others
    at ``spp``. The scale stays one for the session: the pipeline calibrates the one sensor size
    it rectifies"""

    @classmethod
    def from_dict(cls, overrides=None) -> "TwinCameraSettings":
        """The defaults with ``overrides`` (a mapping; None values keep the default; a
        TwinCameraSettings is returned as is), refusing unknown keys by name."""
        if isinstance(overrides, cls):
            return overrides
        overrides = {k: v for k, v in dict(overrides or {}).items() if v is not None}
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise CameraSettingsError(f"unknown twin camera settings: {', '.join(sorted(unknown))}")
        return cls(**overrides)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["stage_spp"] = dict(self.stage_spp)
        return d

    def spp_of(self, kind: str | None) -> int:
        """Samples per pixel of a unit of ``kind`` (None: a configuration)."""
        return spp_of_kind(self.stage_spp, self.spp, kind)

    def __post_init__(self):
        s = self.scale
        if not (isinstance(s, Real) and not isinstance(s, bool) and math.isfinite(s) and 0 < s <= 1):
            raise CameraSettingsError(f"--scale must lie within (0, 1], got {s}")
        object.__setattr__(self, "scale", float(s))
        for name, low in (("spp", 1), ("truth_supersample", 1), ("seed", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= low):
                what = "a positive integer" if low else "0 or a positive integer"
                raise CameraSettingsError(f"--{name.replace('_', '-')} must be {what}, got {v}")
        object.__setattr__(self, "stage_spp", parse_stage_spp(self.stage_spp))
        if self.variant is not None and not (isinstance(self.variant, str) and self.variant):
            raise CameraSettingsError(f"--variant: expected a Mitsuba variant's name, got {self.variant!r}")


UNIT_KINDS = ("intrinsics", "colorchecker", "spectralon", "photon_transfer", "modeling", "drift_reference",
              "configuration")
"""the kinds of unit a session renders: twin.planner.calibration_plan's stage kinds, and the
protocol's configurations"""


def spp_of_kind(stage_spp, spp: int, kind: str | None) -> int:
    """Samples per pixel of a unit of ``kind`` (None: a configuration) under ``stage_spp`` (pairs or
    a mapping), else ``spp``: the one rule of TwinCameraSettings.spp_of and the render tasks."""
    return int(dict(stage_spp or ()).get(kind or "configuration", spp))


def parse_stage_spp(value) -> tuple:
    """((kind, spp), ...) sorted by UNIT_KINDS' order from a mapping, pairs, or the option's text
    'kind=N,kind=N'; a one-line error naming the bad kind or value."""
    if isinstance(value, str):
        pairs = []
        for item in filter(None, (x.strip() for x in value.split(","))):
            kind, eq, n = item.partition("=")
            if not eq:
                raise CameraSettingsError(f"--stage-spp: expected kind=N, got {item!r}")
            try:
                pairs.append((kind.strip(), int(n)))
            except ValueError:
                raise CameraSettingsError(f"--stage-spp: {kind.strip()}: spp must be a positive integer, got {n!r}") from None
        value = pairs
    items = list(value.items()) if isinstance(value, dict) else [tuple(x) for x in (value or ())]
    out = {}
    for kind, n in items:
        if kind not in UNIT_KINDS:
            raise CameraSettingsError(f"--stage-spp: unknown unit kind {kind!r} (expected one of: {', '.join(UNIT_KINDS)})")
        if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
            raise CameraSettingsError(f"--stage-spp: {kind}: spp must be a positive integer, got {n!r}")
        out[kind] = n
    return tuple((k, out[k]) for k in UNIT_KINDS if k in out)


DEFAULTS = TwinCameraSettings()


def scale_text(scale: float) -> str:
    """A scale as the options take it: '1/8' for 0.125, else the number."""
    f = Fraction(scale).limit_denominator(1024)
    return f"1/{f.denominator}" if f.numerator == 1 and float(f) == scale else f"{scale:g}"
