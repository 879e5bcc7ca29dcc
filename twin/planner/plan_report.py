"""Files of a plan: plan.json (fixed keys other tools read), plan_details.json, trajectory.npz and
report.html with its PNG figures. Every file is written to a temporary name and renamed."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from twin import fileio
from twin.errors import RigTwinError
from twin.html_report import escape, figure_png, table, tr

# keys of plan.json, exactly (the contract with other tools)
BUDGET_AXIS_SHARE = 0.25  # the timeline's bars share their axis with the budget line from this share of it
PLAN_KEYS = (
    "n_views", "n_lights", "n_configurations", "configurations", "motion_time_s", "naive_motion_time_s",
    "total_duration_s", "data_volume_bytes", "collisions", "min_clearance_m", "max_velocity_ratio",
    "max_acceleration_ratio", "max_jerk_ratio", "removed_configurations", "joint_limits", "rig_sha256",
    "calibration_stages",
)
# Finite differences of 1 kHz float64 samples resolve limit ratios to about 2e-6: positions up
# to 7 rad carry 7 * 1.1e-16 rad of rounding, which the third difference multiplies by 8 / h^3
# (h = 1 ms): 6e-6 rad/s^3 against a 4 rad/s^3 jerk limit. Ratios are reported at 1e-5.
RATIO_DECIMALS = 5


def plan_json(res) -> dict:
    rig = res.rig
    visited = [res.configurations[i] for i in res.order]
    views = np.unique(np.round([c.view_dir for c in res.configurations], 9), axis=0)
    lights = np.unique(np.round([c.light_dir for c in res.configurations], 9), axis=0)
    out = {
        "n_views": int(len(views)),
        "n_lights": int(len(lights)),
        "n_configurations": len(visited),
        "configurations": [
            {"id": c.id, "view_dir": c.view_dir.tolist(), "light_dir": c.light_dir.tolist(), "joints": q.tolist()}
            for c, q in zip(visited, res.joints)
        ],
        "motion_time_s": res.motion_time_s,
        "naive_motion_time_s": res.naive_motion_time_s,
        "total_duration_s": res.timeline.total_s,
        "data_volume_bytes": res.timeline.data_volume_bytes,
        "collisions": res.collisions,
        "min_clearance_m": res.min_clearance_m,
        "max_velocity_ratio": round(float(res.limit_ratios[0]), RATIO_DECIMALS),
        "max_acceleration_ratio": round(float(res.limit_ratios[1]), RATIO_DECIMALS),
        "max_jerk_ratio": round(float(res.limit_ratios[2]), RATIO_DECIMALS),
        "removed_configurations": res.removed,
        "joint_limits": {j.name: {"vel": j.vel, "acc": j.acc, "jerk": j.jerk} for j in rig.joints},
        "rig_sha256": rig.sha256,
        # typed stages shot before the configurations (twin.planner.calibration_plan), with their times (s)
        "calibration_stages": res.calibration_stages,
    }
    assert tuple(out) == PLAN_KEYS
    return out


def details_json(res) -> dict:
    reasons = {}
    for r in res.removed:
        reasons[r["reason"]] = reasons.get(r["reason"], 0) + 1
    tl = res.timeline.summary()
    return {
        "rig_path": str(Path(res.rig.source).resolve()),
        "pattern": res.pattern.name,
        "pattern_assumptions": res.pattern.assumptions,
        "pattern_views": int(res.pattern.n_views),
        "removed_by_reason": reasons,
        "tsp_method": res.tsp_method,
        "azimuth_sorted_motion_time_s": res.azimuth_sorted_motion_time_s,
        "ordered_over_naive": res.motion_time_s / res.naive_motion_time_s if res.naive_motion_time_s else None,
        "ordered_over_azimuth_sorted": (res.motion_time_s / res.azimuth_sorted_motion_time_s
                                        if res.azimuth_sorted_motion_time_s else None),
        "moves_repaired_after_collision": res.repaired_moves,
        "first_collision": res.first_collision,
        "min_clearance_t_s": res.min_clearance_t,
        "min_clearance_joints": np.asarray(res.min_clearance_q).tolist(),
        "sweep_samples": res.sweep_samples,
        "limit_ratios_unrounded": [float(x) for x in res.limit_ratios],
        "timeline": tl,
        "calibration_motion_s": res.calibration_motion_s,
        "budget_warning": (f"plan takes {tl['total_s'] / 3600:.1f} h, over the {tl['budget_s'] / 3600:g} h budget"
                           if tl["over_budget"] else None),
        "timings_s": res.timings_s,
        "arrivals_swept": res.arrivals_swept,  # moves swept by this plan (the others came from a cache)
        "sweep_workers": res.sweep_workers,
    }


def write_trajectory(path, res):
    t, q, mi = res.trajectory
    fileio.write_npz(path, t=t, q=q, move_index=mi)


# ---------------------------------------------------------------------------------------- figures

def stereographic(d):
    d = np.asarray(d, float)
    return d[..., 0] / (1.0 + d[..., 2]), d[..., 1] / (1.0 + d[..., 2])


def _disk(ax, rig, title):
    th = np.linspace(0, 2 * math.pi, 361)
    ax.plot(np.cos(th), np.sin(th), color="0.6", lw=0.8)
    for el_deg in (30, 60):
        r = math.cos(math.radians(el_deg)) / (1 + math.sin(math.radians(el_deg)))
        ax.plot(r * np.cos(th), r * np.sin(th), color="0.85", lw=0.6)
    e = rig.geometry.min_elevation
    r = math.cos(e) / (1 + math.sin(e))
    ax.plot(r * np.cos(th), r * np.sin(th), "--", color="tab:red", lw=0.7, label=f"{math.degrees(e):g} deg")
    ax.set_aspect("equal")
    ax.set_xlim(-1.08, 1.08)
    ax.set_ylim(-1.08, 1.08)
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


FIGURE_DPI = 110


def figures(res) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = {}
    rig = res.rig
    visited = [res.configurations[i] for i in res.order]
    vd = np.array([c.view_dir for c in visited])
    ld = np.array([c.light_dir for c in visited])

    fig, axs = plt.subplots(1, 2, figsize=(9, 4.6))
    _disk(axs[0], rig, f"camera directions ({len(np.unique(vd.round(9), axis=0))})")
    axs[0].scatter(*stereographic(vd), s=14, c="tab:blue")
    _disk(axs[1], rig, f"light directions ({len(np.unique(ld.round(9), axis=0))})")
    axs[1].scatter(*stereographic(ld), s=5, c="tab:orange")
    rem = [r for r in res.removed if r["reason"] not in ("view_below_min_elevation", "light_below_min_elevation")]
    if rem:
        axs[1].scatter(*stereographic(np.array([r["light_dir"] for r in rem])), s=18, marker="x", c="tab:red",
                       label=f"removed ({len(rem)})")
        axs[1].legend(loc="lower right", fontsize=7)
    fig.suptitle("Sampling pattern, stereographic projection (zenith at the centre, +x right)", fontsize=10)
    figs["directions.png"] = figure_png(fig, FIGURE_DPI)
    plt.close(fig)

    fig, axs = plt.subplots(1, 2, figsize=(9, 4.6))
    for ax, d, name in ((axs[0], vd, "camera"), (axs[1], ld, "light")):
        _disk(ax, rig, f"{name}: visiting order")
        x, y = stereographic(d)
        ax.plot(x, y, "-", lw=0.4, color="0.4")
        ax.scatter(x, y, s=6, c=np.arange(len(x)), cmap="viridis")
    fig.suptitle(f"Ordered path: {res.motion_time_s / 60:.1f} min of motion "
                 f"({res.motion_time_s / res.naive_motion_time_s:.2f} x generation order); colour = order",
                 fontsize=10)
    figs["path.png"] = figure_png(fig, FIGURE_DPI)
    plt.close(fig)

    starts = np.concatenate([[0.0], res.timeline.config_end_s[:-1]]) / 3600.0
    fig, ax = plt.subplots(figsize=(9, 3.2))
    ax.semilogy(starts, np.maximum(res.move_min_clearance, 1e-4) * 1000, ".", ms=3)
    ax.axhline(rig.geometry.safety_margin * 1000, color="tab:red", lw=0.8, label="safety margin")
    ax.set_xlabel("capture time at move start (h)")
    ax.set_ylabel("min clearance in move (mm)\n(capped at the probe)")
    ax.set_title(f"Clearance along the trajectory (min {res.min_clearance_m * 1000:.1f} mm, "
                 f"{res.collisions} collisions)", fontsize=10)
    ax.legend(fontsize=8)
    figs["clearance.png"] = figure_png(fig, FIGURE_DPI)
    plt.close(fig)

    tl = res.timeline
    parts = [("motion", tl.motion_s), ("settle", tl.settle_s), ("shots", tl.shooting_s),
             ("download wait", tl.waiting_for_download_s), ("calibration", tl.calibration_s)]
    fig, axs = plt.subplots(1, 2, figsize=(9, 3.2), gridspec_kw={"width_ratios": [2, 1]})
    axs[0].plot(tl.config_end_s / 3600.0, np.arange(1, tl.n_configurations + 1), lw=1)
    axs[0].set_xlabel("time (h)")
    axs[0].set_ylabel("configurations done")
    axs[0].set_title(f"BTF capture {tl.btf_s / 3600:.2g} h + calibration {tl.calibration_s / 3600:.2g} h", fontsize=10)
    left = 0.0
    for name, v in parts:
        axs[1].barh([0], [v / 3600.0], left=left, label=name)
        left += v / 3600.0
    # the budget line only when the plan is long enough against it for the bars to stay readable;
    # else the budget in words (a 0.8 h plan drawn on a 48 h axis is a sliver)
    if tl.budget_s and tl.total_s >= BUDGET_AXIS_SHARE * tl.budget_s:
        axs[1].axvline(tl.budget_s / 3600.0, color="k", ls="--", lw=1, label="budget")
    elif tl.budget_s:
        axs[1].set_title(f"{tl.total_s / 3600:.2g} h: {100 * tl.total_s / tl.budget_s:.2g} % of the "
                         f"{tl.budget_s / 3600:g} h budget", fontsize=9)
    axs[1].set_yticks([])
    axs[1].set_xlabel("hours")
    axs[1].legend(fontsize=7, loc="upper right")
    figs["timeline.png"] = figure_png(fig, FIGURE_DPI)
    plt.close(fig)
    return figs


def _tightest_picture(res, path):
    """MuJoCo picture of the rig at the smallest clearance of the plan; a note when the machine
    has no offscreen OpenGL (the plan itself does not need one)."""
    # lazy: mujoco (twin.planner.mjcf), for this picture only: importing plan_report loads no mujoco
    from twin.planner.mjcf import render_rig_png

    q = np.asarray(res.min_clearance_q, float)
    try:
        render_rig_png(res.rig, q, path)
    except RigTwinError as e:
        return f"no picture: {e}"
    return (f"{res.min_clearance_m * 1000:.1f} mm at t = {res.min_clearance_t:.1f} s, joints "
            f"{np.degrees(q).round(1).tolist()} deg")


def calibration_groups(stages) -> list:
    """Consecutive stages of one kind, as (kind, count, shots, session time from the first move
    into the group to its last shutter, s)."""
    out, t_prev = [], 0.0
    for s in stages:
        if out and out[-1][0] == s["kind"]:
            k, n, shots, _ = out[-1]
            out[-1] = (k, n + 1, shots + len(s["shots"]), s["end_s"] - t_prev_group)
        else:
            t_prev_group = t_prev
            out.append((s["kind"], 1, len(s["shots"]), s["end_s"] - t_prev))
        t_prev = s["end_s"]
    return out


def calibration_table_html(stages) -> str:
    if not stages:
        return ""
    rows = (tr(escape(k), str(n), str(shots), f"{t / 60:.1f}") for k, n, shots, t in calibration_groups(stages))
    return "<h2>Calibration stages</h2>" + table(rows, head=("stage", "stops", "shots", "minutes"))


def report_html(res, plan, details) -> str:
    tl = res.timeline
    warn = details["budget_warning"]
    rows = [
        ("configurations", f"{plan['n_configurations']} ({plan['n_views']} views, {plan['n_lights']} light directions)"),
        ("removed", ", ".join(f"{k}: {v}" for k, v in details["removed_by_reason"].items()) or "none"),
        ("total duration", f"{tl.total_s / 3600:.2f} h (BTF {tl.btf_s / 3600:.2f} h, calibration {tl.calibration_s / 3600:.2f} h)"),
        ("raw data", f"{plan['data_volume_bytes'] / 1e12:.3f} TB in {tl.n_shots} shots"),
        ("motion time", f"{plan['motion_time_s'] / 60:.1f} min ordered; {plan['naive_motion_time_s'] / 60:.1f} min in "
                        f"generation order; {details['azimuth_sorted_motion_time_s'] / 60:.1f} min sorted by azimuth"),
        ("collisions (swept)", f"{plan['collisions']} in {details['sweep_samples']} samples"),
        ("min clearance", f"{plan['min_clearance_m'] * 1000:.1f} mm"),
        ("limit ratios", f"velocity {plan['max_velocity_ratio']}, acceleration {plan['max_acceleration_ratio']}, "
                         f"jerk {plan['max_jerk_ratio']} (1 kHz finite differences)"),
        ("rig", f"{escape(details['rig_path'])} (sha256 {plan['rig_sha256'][:12]})"),
    ]
    summary = "\n".join(f"<tr><th>{escape(k)}</th><td>{escape(v)}</td></tr>" for k, v in rows)
    assumptions = "".join(f"<li>{escape(a)}</li>" for a in res.pattern.assumptions)
    names = ["directions.png", "path.png", "clearance.png", "timeline.png"]
    imgs = "".join(f'<p><img src="{n}" alt="{n}"></p>' for n in names)
    if details.get("tightest_picture"):
        imgs += (f'<h2>Tightest moment</h2><p>{escape(details["tightest_picture"])}</p>'
                 '<p><img src="tightest.png" alt="rig at its smallest clearance"></p>')
    warns = ([warn] if warn else []) + [w for r in details.get("reliability") or []
                                        for w in (r["warning"], r.get("height_warning")) if w]
    if (details.get("photometric") or {}).get("warning"):
        warns.append(details["photometric"]["warning"])
    banner = "".join(f'<p style="color:#b00;font-weight:bold">{escape(w)}</p>' for w in warns)
    imgs = calibration_table_html(res.calibration_stages) + reliability_html(details.get("reliability")) + imgs
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>Capture plan: {escape(res.pattern.name)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}} th{{text-align:left;padding-right:1em}}
img{{max-width:100%}}</style></head><body>
<h1>Capture plan: {escape(res.pattern.name)} on {escape(res.rig.name)}</h1>
{banner}<table>{summary}</table>
<h2>Pattern assumptions</h2><ul>{assumptions}</ul>
{imgs}
<p>Files: plan.json, plan_details.json, trajectory.npz (1 kHz).</p>
</body></html>
"""


def reliability_html(rel) -> str:
    """The per-sample prediction of twin.planner.reliability as a table (empty without one)."""
    if not rel:
        return ""
    head = ("sample", "relief RMS (mm)", "heights (process stage)", "predicted height error (texel)",
            "reliable down to (deg)", "configurations predicted over half a texel")
    rows = (tr(escape(r["name"]), f"{r['relief_rms_mm']:.3f}",
               escape(r.get("height_path", "refined")
                      + (" (forecast on its height map)" if r.get("height_forecast_texel") is not None else "")),
               f"{r['predicted_height_error_texel']:.2f}",
               f"{r['predicted_reliable_min_elevation_deg']:.0f}"
               + (f" &plusmn; {r['prediction_spread_deg']:.0f}" if r.get("prediction_spread_deg") is not None else "")
               + (
                   f" ({r['predicted_reliable_min_elevation_deg_gated']:.0f} if gated)"
                   if r.get("predicted_reliable_min_elevation_deg_gated") is not None else ""),
               f"{r['configurations_below']} ({r['fraction_below']:.0%})") for r in rel)
    return ("<h2>Registration reliability (predicted)</h2><p>Lowest view elevation at which each sample's "
            "texture registers to half a texel, from its expected relief and what the process stage can do "
            "with this design, on this plan's views: each configuration's registration is predicted from "
            "the share of the height error its view sees on the sample's height map (with a scene; a relief "
            "given as a number is taken as seen whole), and the elevation is where evaluate would find the "
            "crossing (twin.planner.reliability; heights: 'refined' or 'shallow refined' where a "
            "refinement runs, 'stereo' or 'plane' where none can). A shallow sample is refined only if its "
            "normals pass the gloss gate, which its gloss decides: 'if gated' is its reliable elevation "
            "when they do not (its heights stay the plane; a pilot, rigtwin plan --pilot, says which). "
            "&plusmn;: the 90th percentile of how far such predictions lay from the measured elevation on "
            "held-out twin sessions of other designs "
            "(docs/experiments/geometry_holdout.md).</p>"
            + table(rows, head=head))


def write_plan(out_dir, res, reliability=None, photometric=None, design=None):
    """``photometric``: twin.planner.reliability.photometric_check's record; ``design``:
    pipeline.capture_design's record (scale, the stereo's px per texel)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = plan_json(res)
    details = details_json(res)
    details["reliability"] = reliability
    details["photometric"] = photometric
    details["capture_design"] = design
    write_trajectory(out / "trajectory.npz", res)
    for name, data in figures(res).items():
        fileio.write_bytes(out / name, data)
    details["tightest_picture"] = _tightest_picture(res, out / "tightest.png")
    fileio.write_json(out / "plan_details.json", details)
    fileio.write_json(out / "plan.json", plan)
    fileio.write_text(out / "report.html", report_html(res, plan, details))
    return plan, details
