"""The constants of twin.planner.reliability measured from evaluations, and its prediction checked.

For each EVAL_JSON (``rigtwin evaluate --json``) of a session of SCENE: per sample the relief
(RMS of the truth's heights over the extract), the measured height error, and per configuration
the registration against height_error / tan(view elevation). Prints the fitted
HEIGHT_ERROR_FRACTION (height error over relief, samples whose relief exceeds the floor) and
REGISTRATION_GAIN (least squares through the origin of registration on height_err / tan e, views
below 60 deg), then, with the constants twin.planner.reliability holds now, each sample's predicted
reliable_min_elevation_deg against the measured one.

Run: .venv/bin/python benchmarks/reliability_fit.py EVAL_JSON [EVAL_JSON ...] [--scene S]
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np


def main(argv=None):
    from pipeline.evaluate import reliable_min_elevation
    from twin.planner.physical import DEFAULT_PHYSICAL, load_physical
    from twin.planner.reliability import predicted_reliable_min_elevation_deg, relief_from_scene
    from twin.planner.rig import DEFAULT_RIG, load_rig
    from twin.simulator.scene import DEFAULT_SCENE, load_scene

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evals", nargs="+")
    ap.add_argument("--scene", default=str(DEFAULT_SCENE))
    a = ap.parse_args(argv)
    rig = load_rig(DEFAULT_RIG)
    spacing = load_physical(DEFAULT_PHYSICAL).texel_spacing
    relief = {name: r / spacing for _slot, (name, r) in sorted(relief_from_scene(load_scene(a.scene), rig).items())}
    hx, hy, rx, ry = [], [], [], []
    for path in a.evals:
        ev = json.loads(open(path).read())
        print(f"== {path}")
        for s, h_err in zip(ev["samples"], ev["height_rms_texel_per_sample"]):
            rel = relief[s["name"]]
            hx.append(rel)
            hy.append(h_err)
            for c in s["by_configuration"]:
                e, r = c["view_elevation_deg"], c["registration_rms_texel"]
                if r is not None and e < 60:
                    rx.append(h_err / math.tan(math.radians(e)))
                    ry.append(r)
            pred = predicted_reliable_min_elevation_deg(rel)
            cs = s["by_configuration"]
            meas, st = reliable_min_elevation([c["view_elevation_deg"] for c in cs],
                                              [c["registration_rms_texel"] for c in cs], interpolate=True)
            print(f"  {s['name']:9s} relief {rel:.3f} texel, height err {h_err:.3f}; reliable_min_elevation_deg "
                  f"measured {'-' if meas is None else f'{meas:.1f}'} ({st}), predicted {pred:.1f}")
    hx, hy, rx, ry = map(np.asarray, (hx, hy, rx, ry))
    print(f"height error / relief per sample: {', '.join(f'{v:.2f}' for v in hy / hx)}")
    print(f"REGISTRATION_GAIN fit (through the origin, {rx.size} points): {float(rx @ ry / (rx @ rx)):.3f}")


if __name__ == "__main__":
    main()
