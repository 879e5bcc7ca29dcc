"""A pilot calls the gloss gate before the capture (issue 38): each geometry session's
configurations that pass the photometric rules, processed alone (`rigtwin process --configs`, the
session's calibration stages with them), against the whole session's processing.

For each session of benchmarks/geometry_sessions.py: the passing configurations (by
pipeline.photometric.select_observations on the plan's directions, as `rigtwin plan` lists them
in plan_details.json photometric.passing_ids) are processed into OUT/NAME/pilot (skipped where its
manifest exists), and per sample the gloss gate's residual and normal weight
(manifest heightfield.refine) are printed beside the whole session's: the weight `rigtwin plan
--pilot OUT/NAME/pilot` reads (pipeline.capture_design.pilot_normal_weights).

Run: MUJOCO_GL=osmesa nice -n 19 .venv/bin/python benchmarks/gloss_pilot.py [--out out/geometry_holdout] [NAME ...]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from geometry_holdout import photometric_record, session_design  # noqa: E402

from twin.planner.physical import DEFAULT_PHYSICAL, load_physical  # noqa: E402
from twin.planner.rig import DEFAULT_RIG, load_rig  # noqa: E402


def passing_ids(out: Path, rec: dict) -> list:
    """The session's configurations passing the photometric rules, as `rigtwin plan` lists them."""
    _design, design_rec, view_dirs = session_design(out, rec, load_rig(DEFAULT_RIG),
                                                    load_physical(DEFAULT_PHYSICAL).texel_spacing)
    ids = list(view_dirs)  # the session's configurations, in the order capture_design saw them
    return sorted(ids[k] for k in design_rec["photometric"]["passing_indices"])


def windows(manifest_path: Path) -> list:
    """(residual, normal weight) per refined window (geometry_holdout.photometric_record)."""
    man = json.loads(manifest_path.read_text())
    n = len(((man.get("heightfield") or {}).get("refine") or {}).get("windows") or [])
    return [(s["residual_rel"], s["normal_weight"]) for s in photometric_record(man, [str(i) for i in range(n)])["samples"]]


def main(argv=None):
    from pipeline.process import process

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*")
    ap.add_argument("--out", default=str(ROOT / "out" / "geometry_holdout"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    index = json.loads((out / "sessions.json").read_text())
    names = a.names or index.get("order") or list(index["sessions"])
    print("| session | configurations in the pilot | shantung: pilot / whole (residual, weight) | corduroy | cotton | "
          "leather | pilot process s |")
    print("| --- |" + " --- |" * 6)
    for name in names:
        rec = index["sessions"][name]
        ids = passing_ids(out, rec)
        dst = out / name / "pilot"
        t0, secs = time.perf_counter(), "(kept)"
        if not (dst / "manifest.json").exists():
            try:
                process(out / name / "session", dst, configs=ids, workers=0, progress=False)
            except Exception as e:  # a design whose pilot cannot refine: say so, go on
                print(f"| {name} | {len(ids)} | {e} | | | | |")
                continue
            secs = f"{time.perf_counter() - t0:.0f}"
        pw, fw = windows(dst / "manifest.json"), windows(out / name / "btf" / "manifest.json")
        cells = []
        for (pr, pwt), (fr, fwt) in zip(pw, fw):
            f = lambda x, s=".3f": "-" if x is None else format(x, s)  # noqa: E731
            cells.append(f"{f(pr)}, {f(pwt, '.2f')} / {f(fr)}, {f(fwt, '.2f')}")
        print(f"| {name} | {len(ids)} | " + " | ".join(cells) + f" | {secs} |", flush=True)


if __name__ == "__main__":
    main()
