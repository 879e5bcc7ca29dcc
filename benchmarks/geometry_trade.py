"""The geometry trade: what the number of modeling views, the render scale and the spp buy in
height, registration and reliable elevation, and what the stereo costs (issue 20, item 4).

One row per number of views. Inputs: a processed BTF (its calibration, the poses of its
configurations, its session's truth) and the modeling views of a session of the same scene,
scale and spp (default: the BTF's own session; another one, e.g. planned with
``rigtwin plan --modeling-views 140``, gives more views). Of the views whose frame is found, the
N most spread are used (``height_max_views``: farthest-point sampling of the view directions,
from the highest). The stereo is the process stage's own (``pipeline.process.modeling_images``
and ``stereo_heights``, the BTF's options), timed as process CPU time. Its heights go into a
copy of the BTF (manifest and height.exr; the textures linked, not rectified again) and
``pipeline.evaluate.evaluate`` measures the height RMS, the registration per view-elevation band
and ``reliable_min_elevation_deg``. The copy's reflectance is not reported: its textures were
rectified with the BTF's own heights. With ``--rectify`` every configuration is rectified again
with the row's heights (the process stage's own task, ``height_refine.rerectify``), and the row
has the reflectance error too (overall and per band). ``--true-heights`` adds a row rectified
with the truth's heights: the reflectance error that the geometry does not explain.

Run: OMP_NUM_THREADS=1 .venv/bin/python benchmarks/geometry_trade.py --btf B [--views-session S]
     --views 24 70 [--rectify] [--true-heights] [--option KEY=JSON] [--out DIR] [--json OUT.json]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def modeling_views(session_dir, man: dict, progress: bool, rig=None, physical=None):
    """(frame-and-pose records of the session's modeling views, how many there were)."""
    from tqdm import tqdm

    from pipeline.process import modeling_view_task
    from pipeline.session import read_session_input

    sess = read_session_input(session_dir, rig=rig, physical=physical, log=lambda m: None)
    cal = man["calibration"]["intrinsics"]
    # the session's own rig and physical description: the BTF's record may name a folder gone since
    base = {"rig": str(sess.rig.source), "physical": str(sess.physical.source), "K": cal["K"], "dist": cal["dist"],
            "options": man["options"]}
    units = sess.stage_units("modeling")
    recs = [modeling_view_task(dict(base, path=u.files()[0], joints=u.joints))
            for u in tqdm(units, desc="modeling views", disable=not progress, leave=False)]
    return [r for r in recs if r["pose"] is not None], len(units), sess


def _bands(ev, figure, key="registration_by_elevation"):
    """[(band, value)] of one figure per view-elevation band of an EVAL_JSON dict."""
    return [(b["elevation_deg"], b[figure]) for b in ev[key]]


def row(btf, images, cams, n_views, man, sess, work, rectify=False, options=None) -> dict:
    """Stereo on the ``n_views`` most spread views, then evaluate's geometry figures."""
    import numpy as np

    from pipeline.btf_io import write_exr
    from pipeline.evaluate import evaluate
    from pipeline.process import Camera, stereo_heights
    from pipeline.process_options import ProcessOptions
    from pipeline.grid import TexelGrid

    opts = ProcessOptions.from_dict(dict(man["options"], **(options or {}), height_max_views=int(n_views)))
    cal = man["calibration"]["intrinsics"]
    cam = Camera(np.asarray(cal["K"], float), np.asarray(cal["dist"], float))
    grid = TexelGrid.from_dict(man["grid"])
    c0, w0 = time.process_time(), time.perf_counter()
    h, per_sample, _dec, _m = stereo_heights(images, cams, cam, grid, sess.rig, sess.physical, opts)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    out = Path(work) / f"views_{n_views}"
    if rectify:
        from height_refine import rerectify

        rectify_s = time.perf_counter()
        rerectify(man["session"]["dir"], btf, out, h, None)
        m2 = json.loads((out / "manifest.json").read_text())
        m2["options"] = opts.to_dict()
        (out / "manifest.json").write_text(json.dumps(m2))
        rectify_s = time.perf_counter() - rectify_s
    else:
        out.mkdir(parents=True)
        os.symlink(Path(btf).resolve() / "textures", out / "textures")
        shutil.copy(Path(btf) / "manifest.json", out / "manifest.json")
        write_exr(out / "height.exr", h)
    ev = evaluate(man["session"]["dir"], out, progress=False)
    extra = {}
    if rectify:
        extra = {"rectify_wall_s": rectify_s, "reflectance_rel_rms": ev["reflectance_rel_rms"],
                 "reflectance_by_elevation": _bands(ev, "reflectance_rel_rms", "reflectance_by_elevation")}
    return {**extra, "views": int(min(n_views, len(images))), "stereo_cpu_s": cpu, "stereo_wall_s": wall,
            "relief_kept": [bool((p["selection"] or {}).get("relief_kept", True)) for p in per_sample],
            "height_rms_texel": ev["height_rms_texel"], "height_rms_texel_per_sample": ev["height_rms_texel_per_sample"],
            "registration_rms_texel": ev["registration_rms_texel"],
            "registration_by_elevation": _bands(ev, "registration_rms_texel"),
            "reliable_min_elevation_deg": ev["reliable_min_elevation_deg"]}


def truth_row(btf, man, work) -> dict:
    """Every configuration rectified with the true heights (the session's truth): what the
    reflectance error is when the geometry is exact but for the poses."""
    import numpy as np

    from height_refine import rerectify
    from pipeline.evaluate import evaluate, true_height_map
    from pipeline.grid import TexelGrid

    h_true, _ = true_height_map(Path(man["session"]["dir"]) / "truth", TexelGrid.from_dict(man["grid"]))
    h = np.nan_to_num(h_true).astype(np.float32)  # the plane between the samples
    out = Path(work) / "true_heights"
    rerectify(man["session"]["dir"], btf, out, h, None)
    ev = evaluate(man["session"]["dir"], out, progress=False)
    return {"views": "true heights", "height_rms_texel": ev["height_rms_texel"],
            "registration_rms_texel": ev["registration_rms_texel"],
            "registration_by_elevation": _bands(ev, "registration_rms_texel"),
            "reflectance_rel_rms": ev["reflectance_rel_rms"],
            "reflectance_by_elevation": _bands(ev, "reflectance_rel_rms", "reflectance_by_elevation"),
            "reflectance_per_sample": {x["name"]: x["reflectance_rel_rms"] for x in ev["samples"]},
            "reflectance_per_configuration": [
                {"id": c["id"], "view_elevation_deg": c["view_elevation_deg"], "light_elevation_deg": c["light_elevation_deg"],
                 "per_sample": [None if p is None or p[1] <= 0 else (p[0] / p[1]) ** 0.5
                                for p in c.get("reflectance_sq_per_sample") or []]}
                for c in ev["per_configuration"]]}


def _workdir(out):
    """Where the rows' BTF copies go: OUT (kept) or a temporary folder."""
    from contextlib import nullcontext

    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        return nullcontext(out)
    return tempfile.TemporaryDirectory(prefix="geometry_trade_")


def main(argv=None):
    from pipeline.btf_io import read_manifest
    from pipeline.process import Camera, modeling_images

    import numpy as np

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--btf", required=True, help="processed BTF of a twin session (read only)")
    ap.add_argument("--views-session", help="session whose modeling views are used (default: the BTF's)")
    ap.add_argument("--views", type=int, nargs="*", default=[], help="numbers of modeling views, one row each")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--out", help="keep each row's BTF copy under OUT (views_N/, true_heights/); default: a "
                                  "temporary folder")
    ap.add_argument("--rectify", action="store_true", help="rectify every configuration again with each row's "
                                                             "heights and report the reflectance error")
    ap.add_argument("--rig", help="rig YAML in place of the session's record (checked by its sha256)")
    ap.add_argument("--physical", help="physical description YAML in place of the session's record")
    ap.add_argument("--true-heights", action="store_true", help="one more row: every configuration rectified "
                                                                  "with the truth's heights (the geometry's floor)")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=JSON",
                    help="a processing option for every row, e.g. height_mvs_refine='\"pons_2007\"'")
    a = ap.parse_args(argv)
    options = {}
    for o in a.option:
        k, _, v = o.partition("=")
        options[k] = json.loads(v)
    man = read_manifest(a.btf)
    rows = []
    if a.views:
        vrecs, n_all, sess = modeling_views(a.views_session or man["session"]["dir"], man, not a.no_progress,
                                            a.rig, a.physical)
        cal = man["calibration"]["intrinsics"]
        cam = Camera(np.asarray(cal["K"], float), np.asarray(cal["dist"], float))
        from pipeline.grid import TexelGrid

        images, cams, _fbin = modeling_images(vrecs, cam, TexelGrid.from_dict(man["grid"]), sess.rig,
                                              man["options"]["demosaic"])
        print(f"{len(vrecs)} of {n_all} modeling views with a pose; BTF's session: {man['session'].get('dir')}; "
              f"options {options}")
    with _workdir(a.out) as work:
        for n in a.views:
            r = row(a.btf, images, cams, n, man, sess, work, a.rectify, options)
            rows.append(r)
            bands = " ".join(f"{lo:g}-{hi:g}:{v:.2f}" for (lo, hi), v in r["registration_by_elevation"])
            print(f"views {r['views']:4d}  stereo {r['stereo_cpu_s']:7.1f} s CPU  height {r['height_rms_texel']:.3f} "
                  f"(per sample {', '.join(f'{v:.3f}' for v in r['height_rms_texel_per_sample'])}; relief kept "
                  f"{r['relief_kept']})  registration {r['registration_rms_texel']:.3f}  bands {bands}  "
                  f"reliable from {r['reliable_min_elevation_deg']}"
                  + (f"  reflectance {r['reflectance_rel_rms']:.4f}" if "reflectance_rel_rms" in r else ""), flush=True)
    if a.true_heights:
        with _workdir(a.out) as work:
            r = truth_row(a.btf, man, work)
        rows.append(r)
        print(f"true heights: registration {r['registration_rms_texel']:.3f}  reflectance {r['reflectance_rel_rms']:.4f} "
              f"bands " + " ".join(f"{lo:g}-{hi:g}:{v:.3f}" for (lo, hi), v in r["reflectance_by_elevation"]))
        for c in r["reflectance_per_configuration"]:
            print(f"  configuration {c['id']:5d}  view {c['view_elevation_deg']:4.0f}  light {c['light_elevation_deg']:4.0f} deg  "
                  "reflectance per sample " + " ".join("-" if v is None else f"{v:.3f}" for v in c["per_sample"]))
    if a.json:
        Path(a.json).write_text(json.dumps({"btf": str(a.btf), "views_session": a.views_session, "options": options,
                                            "rows": rows},
                                           indent=1))


if __name__ == "__main__":
    main()
