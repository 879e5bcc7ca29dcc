"""`rigtwin process`'s options (pipeline.process): one typed, validated dataclass.

``ProcessOptions.from_dict`` builds it from a mapping of overrides (the CLI's ``--option
KEY=VALUE`` pairs, a stored manifest's ``options``), refusing unknown keys by name; each field is
checked in ``__post_init__`` with a one-line error naming it. ``to_dict`` is the manifest's record
(field order, the values as given)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from numbers import Real

from pipeline.hdr import HDR_METHODS
from pipeline.intrinsics import DEFAULT_DISTORTION, validate_distortion
from pipeline.radiometry import COLOUR_METHODS
from pipeline.raw import DEMOSAIC_METHODS
from twin.errors import RigTwinError

NOISE_SOURCES = ("session", "datasheet")
HEIGHT_REFINE_METHODS = ("photometric",)
HEIGHT_MVS_REFINE_METHODS = ("pons_2007",)


class OptionError(RigTwinError):
    """A processing option that is unknown or out of its range."""


@dataclass(frozen=True)
class ProcessOptions:
    demosaic: str = "bilinear"
    """demosaicing method (pipeline.raw.DEMOSAIC_METHODS)"""
    hdr: str = "granados_2010"
    """HDR merge method (pipeline.hdr.HDR_METHODS; the default is noise-optimal)"""
    colour: str = "affine_thesis"
    """colour model (pipeline.radiometry.COLOUR_METHODS; thesis eq. 3.1)"""
    colour_locations: str = "detect"
    """ColorChecker patch locations: 'detect' (MCC, projected patches as fallback), 'geometry' or a
    corners file"""
    distortion: str = DEFAULT_DISTORTION
    """free terms of the intrinsic calibration (pipeline.intrinsics.DISTORTION_MODELS; the default,
    pipeline.intrinsics.DEFAULT_DISTORTION, has no tangential terms: why is written there)"""
    ellipse_bias: bool = False
    """correct the ellipse-centre bias of the frame targets"""
    heightfield: bool = True
    """False: planar rectification only (height 0)"""
    height_z_range_mm: tuple = (-0.5, 1.5)
    """(low, high) heights searched at the first level (mm)"""
    height_levels: int = 3
    """coarse-to-fine levels of the stereo heights (>= 1)"""
    height_smoothness: float | tuple = 0.05
    """smoothness weight of the stereo heights (>= 0), or one per level"""
    height_max_views: int | None = None
    """modeling views used (None: all)"""
    height_mvs_refine: str | None = "pons_2007"
    """None: off; 'pons_2007': the stereo heights of the samples whose relief is kept moved down the
    gradient of a multi-view matching score through the heightfield itself
    (pipeline.mvs_refine.refine_photoconsistency), when the stereo's images have a pixel per texel or
    more (pipeline.mvs_refine.MVS_MIN_PX_PER_TEXEL)"""
    height_mvs_iterations: int = 100
    """gradient steps of the multi-view refinement (>= 1)"""
    height_refine: str | None = "photometric"
    """None: off; 'photometric': the textures' shading refines the stereo heights and the textures are
    rectified again (pipeline.photometric.refine_btf_height)"""
    height_refine_lambda: float = 0.05
    """weight of the stereo heights against the normals' slopes (per texel, > 0)"""
    noise: str = "session"
    """'session': the photon-transfer pairs when shot, else the datasheet; 'datasheet'"""

    @classmethod
    def from_dict(cls, overrides=None) -> "ProcessOptions":
        """The defaults with ``overrides`` (a mapping, or a ProcessOptions returned as is)."""
        if isinstance(overrides, cls):
            return overrides
        overrides = dict(overrides or {})
        unknown = set(overrides) - {f.name for f in fields(cls)}
        if unknown:
            raise OptionError(f"unknown processing options: {', '.join(sorted(unknown))}")
        return cls(**overrides)

    def to_dict(self) -> dict:
        """The manifest's ``options`` record (as the JSON reads back: lists for tuples)."""
        return dict(asdict(self), height_z_range_mm=list(self.height_z_range_mm))

    def __post_init__(self):
        _one_of("demosaic", self.demosaic, DEMOSAIC_METHODS)
        _one_of("hdr", self.hdr, HDR_METHODS)
        _one_of("colour", self.colour, COLOUR_METHODS)
        if not isinstance(self.colour_locations, str) or not self.colour_locations:
            _fail("colour_locations", f"expected 'detect', 'geometry' or a corners file, got {self.colour_locations!r}")
        try:
            validate_distortion(self.distortion)
        except RigTwinError as e:
            raise OptionError(f"option {e}") from None
        for name in ("ellipse_bias", "heightfield"):
            if not isinstance(getattr(self, name), bool):
                _fail(name, f"expected true or false, got {getattr(self, name)!r}")
        z = self.height_z_range_mm
        if not (isinstance(z, (list, tuple)) and len(z) == 2 and all(_real(v) for v in z) and z[0] < z[1]):
            _fail("height_z_range_mm", f"expected [low, high] with low < high, got {z!r}")
        object.__setattr__(self, "height_z_range_mm", tuple(z))
        _integer("height_levels", self.height_levels, 1)
        s = self.height_smoothness
        if not (all(_real(v) and v >= 0 for v in s) if isinstance(s, (list, tuple)) else _real(s) and s >= 0):
            _fail("height_smoothness", f"expected a weight >= 0 or one per level, got {s!r}")
        if self.height_max_views is not None:
            _integer("height_max_views", self.height_max_views, 2)
        if self.height_mvs_refine is not None:
            _one_of("height_mvs_refine", self.height_mvs_refine, HEIGHT_MVS_REFINE_METHODS)
        _integer("height_mvs_iterations", self.height_mvs_iterations, 1)
        if self.height_refine is not None:
            _one_of("height_refine", self.height_refine, HEIGHT_REFINE_METHODS)
        if not (_real(self.height_refine_lambda) and self.height_refine_lambda > 0):
            _fail("height_refine_lambda", f"expected a weight > 0, got {self.height_refine_lambda!r}")
        _one_of("noise", self.noise, NOISE_SOURCES, "source")


def _fail(name, why):
    raise OptionError(f"option {name}: {why}")


def _one_of(name, value, known, what="method"):
    if not isinstance(value, str) or value not in known:
        _fail(name, f"unknown {what} {value!r}; known: {', '.join(map(repr, known))}")


def _real(v) -> bool:
    return isinstance(v, Real) and not isinstance(v, bool)


def _integer(name, v, minimum):
    if not (isinstance(v, int) and not isinstance(v, bool) and v >= minimum):
        _fail(name, f"expected an integer >= {minimum}, got {v!r}")
