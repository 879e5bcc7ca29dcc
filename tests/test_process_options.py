"""`rigtwin process`'s options (pipeline.process_options.ProcessOptions): defaults, the manifest's
record, and one-line errors naming the field."""
import json

import pytest

from pipeline.process import DEFAULTS, ProcessError, process
from pipeline.process_options import OptionError, ProcessOptions


def test_defaults_and_manifest_record():
    o = ProcessOptions()
    assert o.distortion == "k1k2k3" and o.height_z_range_mm == (-0.5, 1.5) and o.height_refine == "photometric"
    assert DEFAULTS == o.to_dict() and list(DEFAULTS)[:2] == ["demosaic", "hdr"]
    assert DEFAULTS["height_z_range_mm"] == [-0.5, 1.5]  # as the manifest's JSON reads back
    back = ProcessOptions.from_dict(json.loads(json.dumps(o.to_dict())))
    assert back == o and ProcessOptions.from_dict(o) is o
    o2 = ProcessOptions.from_dict({"heightfield": False, "height_refine": None, "height_smoothness": [0.1, 0.2, 0.3]})
    assert not o2.heightfield and o2.height_refine is None and o2.demosaic == "bilinear"


@pytest.mark.parametrize("overrides, field", [
    ({"distortion": "k9"}, "distortion"), ({"height_refine": "magic"}, "height_refine"),
    ({"colour": "magic"}, "colour"), ({"hdr": "fast"}, "hdr"), ({"demosaic": 3}, "demosaic"),
    ({"height_levels": 0}, "height_levels"), ({"height_levels": 2.5}, "height_levels"),
    ({"height_z_range_mm": [1.5, -0.5]}, "height_z_range_mm"), ({"height_z_range_mm": [1]}, "height_z_range_mm"),
    ({"height_smoothness": -1}, "height_smoothness"), ({"height_max_views": 1}, "height_max_views"),
    ({"height_refine_lambda": 0}, "height_refine_lambda"), ({"heightfield": "no"}, "heightfield"),
    ({"ellipse_bias": 1}, "ellipse_bias"), ({"noise": "guess"}, "noise"), ({"colour_locations": ""}, "colour_locations"),
])
def test_bad_values_name_the_field(overrides, field):
    with pytest.raises(OptionError, match=f"^option {field}: ") as e:
        ProcessOptions.from_dict(overrides)
    assert "\n" not in str(e.value)


def test_unknown_names_and_workers():
    with pytest.raises(OptionError, match="unknown processing options: nope, zz"):
        ProcessOptions.from_dict({"zz": 1, "nope": 2})
    with pytest.raises(ProcessError, match="workers: expected an integer >= 0"):
        process("no-such-session", "no-such-out", workers=-1)
