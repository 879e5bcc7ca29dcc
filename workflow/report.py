"""DIR/report.html of `rigtwin validate`: the page a person reads before starting the real run.
Self-contained (figures inlined as PNG)."""
from __future__ import annotations

import json

from pipeline.eval_report import elevation_plots, error_images
from pipeline.grid import TexelGrid
from twin import fileio
from twin.planner.physical import load_physical
from twin.simulator.scene import load_scene
from twin.html_report import escape, fmt, img_b64, img_file, page_head, table, tr

# figures are written with fmt's three significant digits: their run-to-run spread (seeds, load) is in the third

COLOURS = {"pass": "#070", "limited": "#567", "warn": "#b60", "fail": "#b00"}


def verdict_html(summary) -> str:
    """The verdict and the table of checks, each figure coloured with its bound beside it."""
    v = summary.get("verdict")
    if not v:
        return ""
    n = summary.get("check_counts", {})
    rows = "".join(
        f"<tr><td style='color:{COLOURS[c['status']]};font-weight:bold'>{c['status'].upper()}</td>"
        f"<td>{escape(c['label'])}<br><span class=u>{escape(c.get('kind', ''))}</span></td>"
        f"<td style='color:{COLOURS[c['status']]};text-align:right'>"
        f"{fmt(c['value'])}</td><td class=u>{escape(c['unit'])}</td><td>{escape(c['bound'])}</td>"
        f"<td class=u>{escape(c['note'])}</td></tr>" for c in summary["checks"])
    return (f"<h2 style='color:{COLOURS[v]}'>Verdict: {v.upper()}</h2><p>{n.get('pass', 0)} pass, "
            f"{n.get('limited', 0)} limited by preset, {n.get('warn', 0)} warn, {n.get('fail', 0)} fail. "
            "Fail and warn are about the protocol (fix it before the run) or a regression of the software; "
            f"limited by preset: the twin at preset {escape(summary['preset']['name'])} cannot show the figure good "
            "enough for a real capture (its own floor is above the capture's bound), not a fault of the protocol "
            "(workflow/verdict.py).</p><table class=v><tr><th></th><th>check</th><th>value</th><th></th>"
            f"<th>bound</th><th>note</th></tr>{rows}</table>")


def exposure_html(exp) -> str:
    if not exp:
        return ""
    rows = []
    for cid, cov in sorted(exp["per_configuration"].items(), key=lambda kv: int(kv[0])):
        bad = [(n, c) for n, c in cov.items() if c["pixels"] and (c["clipped"] > exp["max_clipped"]
                                                                  or c["noisy"] > exp["max_noisy"])]
        for n, c in bad:
            rows.append((f"c{int(cid):04d} {n}", f"{100 * c['clipped']:.2g} % / {100 * c['noisy']:.2g} %"
                         f" / {100 * c['shadowed']:.2g} %", "clipped / noise floor / shadowed"))
    b = exp.get("suggested_bracket")
    text = (f"<p>From the twin's radiance before noise: per configuration and sample, the share of pixels "
            f"clipped in the shortest exposure ({exp['exposures_s'][0]:g} s) and below SNR {exp['noise_snr']:g} in "
            f"the longest unclipped one (bounds {100 * exp['max_clipped']:g} % and {100 * exp['max_noisy']:g} %); "
            f"shadowed pixels (below the floor even at 30 s) are listed, not failed. Largest shares: clipped "
            f"{100 * (exp['max_clipped_share'] or 0):.2g} %, noise floor {100 * (exp['max_noisy_share'] or 0):.2g} %."
            "</p>")
    if b:
        text += (f"<p>Suggested bracket: {', '.join(f'{x:.3g}' for x in b['exposures_s'])} s ({b['n_shots']} shots, "
                 f"{b['hours_added']:+.2f} h on the capture)" + ("; " + "; ".join(b["notes"]) if b["notes"] else "")
                 + "</p>")
    return "<h2>Exposure coverage</h2>" + text + (_table(rows) if rows else "<p>Every configuration is covered.</p>")


def closed_loop_html(rc: dict, rc_dir) -> str:
    """The closed loop (pipeline.render_check): per configuration the figures, then the images
    (truth, the fitted model rendered, signed difference)."""
    if not rc:
        return ""
    rows = [tr(escape(r["label"]), fmt(r.get("view_elevation_deg")), str(r.get("pixels")), fmt(r.get("rel_rms")),
               fmt(r.get("ssim")), fmt(r.get("noise_rel_rms"))) for r in rc.get("configurations", [])]
    imgs = "".join(f"<p>{escape(r['label'])}<br>" + img_file(rc_dir / r["image"], 480) + "</p>"
                   for r in rc.get("configurations", []) if r.get("image"))
    prev = rc.get("previews") or {}
    if prev:
        imgs += ("<h3>Material preview: the captured BTF on a draped cloth</h3><p>" + "".join(
            f"<span style='display:inline-block;text-align:center'>{escape(k)}<br>"
            + img_file(rc_dir / v["file"], 320) + "</span> " for k, v in prev.items())
                 + "</p><p>Sky and a 40 deg sun; the captured texels tiled 4 times across the cloth "
                 "(twin.simulator.preview).</p>")
    return (f"<h2>Closed loop: the fitted model rendered against the truth</h2><p>Sample {escape(str(rc.get('sample')))}, "
            f"scale {fmt(rc.get('scale'))}, {rc.get('spp')} spp: the twin photographs the fitted neural model (the "
            "<code>btf</code> material) and the true sample at views the protocol did not shoot and at shot ones. "
            "Relative RMS over the sample's pixels; the noise floor is the truth against itself at another seed (at "
            "this scale and spp the Monte Carlo noise dominates the figure).</p>"
            + table(rows, ("configuration", "view elevation (deg)", "pixels", "rel RMS", "SSIM", "noise floor rel RMS"))
            + f"<p>Each image: truth, reconstruction, signed difference "
            f"(red brighter, blue darker; full scale 25 % of the truth's 99th percentile).</p>{imgs}")


def window_names(scene_path) -> dict:
    """{pipeline window index: sample name}: the twin's truth index (twin.simulator.capture.TruthWriter)."""

    scene = load_scene(scene_path)
    phys = load_physical(scene.physical) if scene.physical else None
    slots = list(phys.slots) if phys else [smp.slot for smp in scene.samples]
    return {slots.index(smp.slot): smp.name for smp in scene.samples}


def _table(rows) -> str:
    """(label, value, unit) rows as a table, the value through fmt."""
    return table(tr(escape(k), fmt(v), escape(u), classes=("", "", "u")) for k, v, u in rows)


def protocol_coverage_html(summary) -> str:
    """What was validated of the user's protocol, and at what fidelity per stage."""
    proto = summary.get("protocol") or {}
    n = proto.get("n_configurations")
    rows = [("planned (reach, collisions, clearance, limits, timeline, data)", proto.get("planned"), f"of {n}"),
            ("run on the emulated servos (every stop, time-scaled)", proto.get("run"), f"of {n}"),
            ("exposure-checked (coarse render)", proto.get("exposure_checked"), f"of {n}"),
            ("rendered, processed and evaluated", proto.get("rendered"), f"of {n}"),
            ("calibration stages (all rendered)", proto.get("n_calibration_stages"), "")]
    fid = "".join(f"<tr><td>{escape(r['stage'])}</td><td>{escape(r['covers'])}</td><td class=u>"
                  f"{escape(r.get('text') or r['fidelity'])}</td><td class=u>{escape(r.get('reason') or '')}</td></tr>"
                  for r in summary.get("stage_fidelity") or [])
    strata = "".join(f"<tr><td>{escape(st['name'])}</td><td>{st['N']}</td><td>{len(st['ids'])}</td></tr>"
                     for st in proto.get("strata") or [])
    return ("<h2>What was validated</h2>" + _table(rows)
            + "<h3>Fidelity per stage</h3><table class=v><tr><th>stage</th><th>covers</th><th>fidelity</th><th>why</th></tr>"
            + fid + "</table><h3>Strata of the rendered subset</h3><table class=v><tr><th>stratum</th>"
            "<th>configurations</th><th>rendered</th></tr>" + strata + "</table>")


def _interval(e) -> str:
    if not e:
        return "-"
    return f"{fmt(e['value'])} [{fmt(e['low'])}, {fmt(e['high'])}]"


def estimates_html(est) -> str:
    """The whole protocol's figures with their 90 % intervals, overall and per elevation band."""
    if not est:
        return ""
    rows = [(name.replace("_", " "), _interval(est.get(name)), "whole protocol, 90 % interval")
            for name in ("reflectance_rel_rms", "registration_rms_texel", "registration_rms_texel_planar",
                         "frame_detect_failures")]
    band = "".join(f"<tr><td>{escape(b['band'])}</td><td>{b['n_configurations']}</td>"
                   f"<td>{_interval(b.get('reflectance_rel_rms'))}</td><td>{_interval(b.get('registration_rms_texel'))}"
                   f"</td></tr>" for b in est.get("by_elevation") or [])
    return ("<h2>The whole protocol's reconstruction (estimated from the rendered subset)</h2>"
            + table(tr(escape(k), v, escape(u), classes=("", "", "u")) for k, v, u in rows)
            + "<table class=v><tr><th>view elevation</th><th>configurations</th><th>reflectance rel. RMS</th>"
              "<th>registration RMS (texel)</th></tr>" + band + "</table>")


def imperfections_html(summary) -> str:
    """The scene's imperfections (the twin's truth: on or off, each with its source) and, when
    validate was given one, the error budget of `rigtwin study budget`: each imperfection's change
    of the figures against the ideal twin."""
    imp = summary.get("imperfections")
    if not imp:
        return ""
    rows = "".join(tr(escape(n), "on" if d.get("on") else "off", escape(d.get("source", "")), classes=("", "", "u"))
                   for n, d in imp.items())
    out = ("<h2>Imperfections of the twin (its truth; process never reads them)</h2>"
           + table([rows], head=("imperfection", "in this scene", "magnitude's source")))
    eb = summary.get("error_budget")
    if not eb:
        return out + ("<p>Which of them spoils a capture most: <code>rigtwin study budget --scene S --plan P</code>, "
                      "then <code>rigtwin validate --error-budget DIR</code> shows it here.</p>")
    names = eb["figures"]
    head = ("row",) + tuple(label for _, label in names) + ("source",)
    body = [tr("ideal twin", *(fmt(eb["ideal"].get(k)) for k, _ in names), "the scene, every imperfection off",
               classes=("",) * (len(names) + 1) + ("u",))]
    body += [tr(escape(r["row"]), *(fmt(r["change"].get(k)) for k, _ in names), escape(r["source"]),
                classes=("",) * (len(names) + 1) + ("u",)) for r in eb["rows"]]
    d = eb.get("drift_countermeasure") or {}
    rr = d.get("reflectance_rel_rms") or {}
    return (out + f"<h3>Error budget ({escape(eb['path'])}: scale {escape(str(eb.get('scale')))}, "
            f"{eb.get('spp')} spp; change of each figure against the ideal twin)</h3>" + table(body, head=head)
            + (f"<p>LED drift countermeasure: reflectance rel. RMS ideal {fmt(rr.get('ideal'))}, drift "
               f"{fmt(rr.get('drift'))}, drift with the Spectralon references {fmt(rr.get('drift_with_reference'))}"
               "</p>" if rr else ""))


def write_report(path, summary: dict, results: dict):

    st = summary["stages"]
    plan = st["plan"]["figures"]
    ev = st["evaluate"]["figures"]
    fit = st["fit"]["figures"]
    run = st["run"]["figures"]
    proto = summary.get("protocol") or {}
    parts = [f"<h1>Capture validation: {escape(summary['pattern'])} pattern, {proto.get('n_configurations')} "
             f"configurations, preset {escape(summary['preset']['name'])}</h1>",
             f"<p>{escape(proto.get('title', ''))}<br>rig {escape(summary['rig'])}<br>scene "
             f"{escape(summary['scene'])}</p>"]
    parts.append(verdict_html(summary))
    parts.append(protocol_coverage_html(summary))
    parts.append(imperfections_html(summary))
    fails = (summary.get("thresholds") or {}).get("failures")
    if fails:
        parts.append("<h2 class=bad>Thresholds exceeded</h2>" + _table(
            [(f["figure"], f["value"], f["bound"]) for f in fails]))
    elif summary.get("thresholds"):
        parts.append("<p class=good>Every threshold holds.</p>")
    dur = plan.get("total_duration_s")
    parts.append("<h2>Protocol</h2>" + _table([
        ("configurations", plan.get("n_configurations"), f"{plan.get('n_views')} views"),
        ("capture duration", None if dur is None else dur / 3600, "h"),
        ("motion time", None if plan.get("motion_time_s") is None else plan["motion_time_s"] / 60, "min"),
        ("data volume", None if plan.get("data_volume_bytes") is None else plan["data_volume_bytes"] / 1e12, "TB"),
        ("swept collisions", plan.get("collisions"), ""),
        ("minimum clearance", None if plan.get("min_clearance_m") is None else plan["min_clearance_m"] * 1e3, "mm"),
        ("velocity / acceleration / jerk ratio", f"{plan.get('max_velocity_ratio')} / {plan.get('max_acceleration_ratio')}"
                                                 f" / {plan.get('max_jerk_ratio')}", "of the limits"),
        ("emulated run", f"{run.get('completed')} of {run.get('total')}",
         f"configurations ({proto.get('rendered')} shot, the rest dry stops)"),
        ("session time measured / predicted", f"{fmt(run.get('measured_duration_s'))} / "
                                              f"{fmt(run.get('predicted_duration_s'))}",
         "s (virtual: the rig's clock, the twin camera's compute excluded)"),
    ]))
    parts.append(exposure_html(summary.get("exposure")))
    pdir = results["plan"].dir
    parts.append("<h3>Sampling pattern and tightest configuration</h3>" + img_file(pdir / "directions.png", 640)
                 + img_file(pdir / "tightest.png", 480) + img_file(pdir / "timeline.png", 640))
    parts.append("<h2>Calibration</h2>" + _table([
        ("focal length relative error", ev.get("focal_rel_err"), ""),
        ("principal point error", ev.get("principal_point_err_px"), "px (full resolution)"),
        ("reprojection RMS", ev.get("reproj_rms_px"), "px"),
        ("pose rotation error (max)", ev.get("pose_rot_err_deg"), "deg"),
        ("pose translation error (max)", ev.get("pose_trans_err_mm"), "mm"),
        ("frame detection failures", ev.get("frame_detect_failures"), "configurations"),
        ("colour dE2000 mean / max", f"{fmt(ev.get('colour_deltaE2000_mean'))} / {fmt(ev.get('colour_deltaE2000_max'))}",
         "affine (thesis eq. 3.1)"),
    ]))
    parts.append(estimates_html(summary.get("estimates")))
    parts.append("<h2>Reconstruction of the rendered subset</h2>" + _table([
        ("reflectance relative RMS", ev.get("reflectance_rel_rms"), f"{ev.get('reflectance_block_texels')}-texel blocks"),
        ("reflectance relative RMS per texel", ev.get("reflectance_rel_rms_texel"), ""),
        ("registration RMS with the heightfield", ev.get("registration_rms_texel"), "texel"),
        ("registration RMS, planar", ev.get("registration_rms_texel_planar"), "texel"),
        ("height RMS", ev.get("height_rms_texel"), "texel"),
        *[(f"reliable down to (registration < 0.5 texel), {x.get('name')}, measured / predicted",
           f"{fmt(x.get('reliable_min_elevation_deg'))} / "
           f"{fmt(plan.get('predicted_reliable_min_elevation_deg', {}).get(x.get('name')))}",
           "deg view elevation" + {"lower_bound": " (every view passed: at most)", "none": " (the highest view failed)"}
           .get(x.get("reliable_status"), "")) for x in ev.get("samples", [])],
        ("HDR SNR gain", ev.get("hdr_snr_gain_db"), "dB against the best single exposure"),
    ]))
    ev_full = json.loads((results["evaluate"].dir / "eval.json").read_text())
    grid = TexelGrid.from_dict(json.loads((results["process"].dir / "manifest.json").read_text())["grid"])
    parts.append(img_b64(elevation_plots(ev_full), 1100))
    parts.append(img_b64(error_images(ev_full, results["run"].dir, results["process"].dir, grid,
                                   names=window_names(summary["scene"])), 1000))
    base = fit.get("baselines", {}) if isinstance(fit, dict) else {}
    rows = [("neural RMS / held-out angles", f"{fmt(fit.get('rms'))} / {fmt(fit.get('rms_heldout_angles'))}",
             f"latent {summary['preset']['fit_latent']}"),
            ("compression ratio", fit.get("compression_ratio"), ""), ("train time", fit.get("train_time_s"), "s")]
    for name, b in base.items():
        if isinstance(b, dict):
            rows.append((name, f"{fmt(b.get('rms'))} / {fmt(b.get('rms_heldout_angles'))}", "RMS / held-out angles"))
    parts.append("<h2>Neural model against PCA</h2>" + _table(rows))
    if "render_check" in results:
        parts.append(closed_loop_html(st["render_check"]["figures"], results["render_check"].dir))
    parts.append("<h2>Time per stage</h2>" + _table(
        [(k, v.get("seconds"), "s" + (" (up to date, skipped)" if v.get("skipped") else "")) for k, v in st.items()]))
    css = ("body{font-family:sans-serif;max-width:1200px;margin:auto}td,th{padding:2px 12px}td.u{color:#666}"
           ".bad{color:#b00}.good{color:#070}table.v{border-collapse:collapse}table.v td{border-bottom:1px solid #ddd}"
           "th{text-align:left}")
    page = page_head("rigtwin validate", css) + "".join(parts)
    fileio.write_text(path, page)
