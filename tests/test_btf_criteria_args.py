"""benchmarks/btf_criteria.py --unified-set parsing (the benchmark itself takes hours)."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
btf_criteria = pytest.importorskip("btf_criteria")


def test_unified_set_types_fields_as_their_defaults():
    got = btf_criteria._config_fields(["permute_rgb=false", "m=800", "lr=5e-3", "loss=l1", "permute_rgb=1"])
    assert got == {"permute_rgb": True, "m": 800, "lr": 0.005, "loss": "l1"}  # the last one wins
    assert type(got["m"]) is int and type(got["lr"]) is float


@pytest.mark.parametrize("item, message", [
    ("permute_rgb=nah", "'nah' is not a valid bool"),
    ("m=8.5", "'8.5' is not a valid int"),
    ("colour=1", "FIELD one of latent, m,"),
    ("m", "expected FIELD=VALUE"),
])
def test_unified_set_names_the_bad_item(item, message):
    with pytest.raises(SystemExit, match=message):
        btf_criteria._config_fields([item])
