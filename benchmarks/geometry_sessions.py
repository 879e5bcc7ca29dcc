"""The held-out geometry sessions of issue 38: plan, simulate, process and evaluate each design.

A set of sessions of different designs on scenes/default.yaml (patterns fibonacci, grid and
random subsets of the thesis plan, 20 to 44 configurations, scales 1/8 and 1/4, a seed each), each
run through the user's commands at their defaults:

    rigtwin plan --pattern P ... --out PLAN --no-progress
    rigtwin simulate --scene S --plan PLAN --out OUT/NAME/session --scale X --spp N --seed K [--configs IDS]
    rigtwin process OUT/NAME/session --out OUT/NAME/btf
    rigtwin evaluate OUT/NAME/session OUT/NAME/btf --json OUT/NAME/eval.json

Writes OUT/NAME/eval.json per session and OUT/sessions.json (each session's design, its
configuration ids, command lines, wall time per stage). A stage whose output exists and whose
command line (and the upstream stage's) matches the one it was made with (OUT/NAME/stamps.json)
is skipped, so a rerun redoes only what changed. Plans are shared between sessions of the same
pattern (OUT/_plans/KEY). A thesis subset is picked from the plan with an explicit seed.

Run: nice -n 19 .venv/bin/python benchmarks/geometry_sessions.py [--out out/geometry_holdout]
     [--only NAME,NAME] [--list]
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.photometric import PS_DEFAULTS, select_observations

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from session_figures import pick_configurations  # noqa: E402  (the README's 13-view rule, reused)

SCENE = "scenes/default.yaml"

# name -> design. plan: the `rigtwin plan` pattern arguments; subset: None (every configuration
# of the plan), ("spread", n) (pick_configurations: n view elevations spread from the highest to
# the lowest) or ("random", n, seed) (n configurations drawn without replacement, view >= 5 deg).
SESSIONS = [
    {"name": "fib8x8_q4_s3", "plan": ["--pattern", "fibonacci", "--n-views", "8", "--n-lights", "8"],
     "subset": None, "scale": "1/4", "spp": 16, "seed": 3,
     "why": "issue 38's own case: fibonacci 8x8 (42 configurations) at 1/4, 16 spp, seed 3"},
    {"name": "fib6x6_e8_s1", "plan": ["--pattern", "fibonacci", "--n-views", "6", "--n-lights", "6"],
     "subset": None, "scale": "1/8", "spp": 16, "seed": 1, "why": "a small fibonacci plan (20 configurations) at 1/8"},
    {"name": "grid3r36_e8_s2", "plan": ["--pattern", "grid", "--grid-n", "3"], "subset": ("random", 36, 2),
     "scale": "1/8", "spp": 16, "seed": 2, "why": "half of the 3x3 grid plan (views at 6, 34, 90 deg) at 1/8"},
    {"name": "thesis30r_e8_s4", "plan": ["--pattern", "thesis"], "subset": ("random", 30, 4),
     "scale": "1/8", "spp": 8, "seed": 4, "why": "a random 30 of the thesis plan at 1/8"},
    {"name": "fib10x6_e8_s6", "plan": ["--pattern", "fibonacci", "--n-views", "10", "--n-lights", "6"],
     "subset": None, "scale": "1/8", "spp": 8, "seed": 6, "why": "a view-rich fibonacci plan (44 configurations) at 1/8"},
    {"name": "thesis20_q4_s5", "plan": ["--pattern", "thesis"], "subset": ("random", 20, 5),
     "scale": "1/4", "spp": 8, "seed": 5, "why": "a random 20 of the thesis plan at 1/4"},
    # two more 1/4 designs with both refinements and views under 15 deg (added when fibonacci 8x8's
    # refined corduroy registered 20 % better at low views than the model): 7 passing configurations
    # whose lights span 3 dimensions well (spread 0.87), and 5 whose lights barely do (0.29)
    {"name": "thesis20_q4_s7", "plan": ["--pattern", "thesis"], "subset": ("random", 20, 7),
     "scale": "1/4", "spp": 8, "seed": 7, "why": "another random 20 of the thesis plan at 1/4 (7 pass, well spread)"},
    {"name": "thesis20_q4_s11", "plan": ["--pattern", "thesis"], "subset": ("random", 20, 11),
     "scale": "1/4", "spp": 8, "seed": 11, "why": "a random 20 of the thesis plan at 1/4 (5 pass, lights spread 0.29)"},
    # and two more 1/8 designs refined by the normals alone (thesis 30 and fibonacci 10x6 were the only two)
    {"name": "thesis30r_e8_s13", "plan": ["--pattern", "thesis"], "subset": ("random", 30, 13),
     "scale": "1/8", "spp": 8, "seed": 13, "why": "another random 30 of the thesis plan at 1/8 (7 pass)"},
    {"name": "thesis24r_e8_s8", "plan": ["--pattern", "thesis"], "subset": ("random", 24, 8),
     "scale": "1/8", "spp": 8, "seed": 8, "why": "a random 24 of the thesis plan at 1/8 (8 pass)"},
    # and four fibonacci designs of other view and light counts, two at each scale
    {"name": "fib7x7_q4_s9", "plan": ["--pattern", "fibonacci", "--n-views", "7", "--n-lights", "7"],
     "subset": None, "scale": "1/4", "spp": 8, "seed": 9, "why": "fibonacci 7x7 (30 configurations, 10 pass) at 1/4"},
    {"name": "fib6x8_q4_s10", "plan": ["--pattern", "fibonacci", "--n-views", "6", "--n-lights", "8"],
     "subset": None, "scale": "1/4", "spp": 8, "seed": 10, "why": "fibonacci 6x8 (34 configurations, 6 pass) at 1/4"},
    {"name": "fib9x5_e8_s12", "plan": ["--pattern", "fibonacci", "--n-views", "9", "--n-lights", "5"],
     "subset": None, "scale": "1/8", "spp": 8, "seed": 12, "why": "fibonacci 9x5 (40 configurations, 6 pass) at 1/8"},
    {"name": "fib12x4_e8_s14", "plan": ["--pattern", "fibonacci", "--n-views", "12", "--n-lights", "4"],
     "subset": None, "scale": "1/8", "spp": 8, "seed": 14, "why": "fibonacci 12x4 (44 configurations, 11 pass) at 1/8"},
    # fourth round: two 1/8 designs made after the height forecast (pipeline.height_forecast) was fixed
    {"name": "thesis28r_e8_s19", "plan": ["--pattern", "thesis"], "subset": ("random", 28, 19),
     "scale": "1/8", "spp": 8, "seed": 19, "why": "a random 28 of the thesis plan at 1/8 (6 pass)"},
    {"name": "fib8x6_e8_s17", "plan": ["--pattern", "fibonacci", "--n-views", "8", "--n-lights", "6"],
     "subset": None, "scale": "1/8", "spp": 8, "seed": 17, "why": "fibonacci 8x6 at 1/8"},
]

# the same designs as two 1/8 sessions above, rendered with another seed (--replicates, written to
# out/geometry_replicates, outside the held-out set): is the corduroy's refined fraction at 1/8
# (0.47 on thesis24r_e8_s8, 0.62 on thesis30r_e8_s4) the design's or its render noise's?
REPLICATES = [
    {"name": "thesis24r_e8_s8_r15", "plan": ["--pattern", "thesis"], "subset": ("random", 24, 8),
     "scale": "1/8", "spp": 8, "seed": 15, "why": "thesis24r_e8_s8's configurations, render seed 15"},
    {"name": "thesis30r_e8_s4_r16", "plan": ["--pattern", "thesis"], "subset": ("random", 30, 4),
     "scale": "1/8", "spp": 8, "seed": 16, "why": "thesis30r_e8_s4's configurations, render seed 16"},
]


def plan_key(plan_args) -> str:
    return "_".join(a.lstrip("-").replace("-", "") for a in plan_args)


def pick_subset(plan: dict, subset) -> list | None:
    """Configuration ids of ``subset`` (see SESSIONS) from a plan.json dict; None: all of them."""
    if subset is None:
        return None
    cfgs = plan["configurations"]
    if subset[0] == "spread":
        return pick_configurations(plan, int(subset[1]))
    if subset[0] == "random":
        n, seed = int(subset[1]), int(subset[2])
        ok = [c["id"] for c in cfgs if math.degrees(math.asin(max(-1.0, min(1.0, c["view_dir"][2])))) >= 5.0]
        rng = np.random.default_rng(seed)
        return sorted(int(i) for i in rng.choice(ok, size=n, replace=False))
    raise ValueError(f"unknown subset {subset!r}")


def _sha(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def _run(cmd, log: Path) -> float:
    t0 = time.perf_counter()
    with open(log, "a") as f:
        f.write(f"$ {' '.join(cmd)}\n")
        f.flush()
        r = subprocess.run(cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(cmd)} (log {log})")
    return time.perf_counter() - t0


def rigtwin(*args) -> list:
    return [sys.executable, "-m", "rigtwin", *map(str, args)]


def run_session(s: dict, out: Path, log=print) -> dict:
    """Plan (shared), simulate, process and evaluate one session; returns its sessions.json record."""
    d = out / s["name"]
    d.mkdir(parents=True, exist_ok=True)
    stamps_path = d / "stamps.json"
    stamps = json.loads(stamps_path.read_text()) if stamps_path.exists() else {}
    old = dict(stamps)
    rec = {k: s[k] for k in ("name", "why", "scale", "spp", "seed")}
    rec.update(plan_args=list(s["plan"]), subset=list(s["subset"]) if s["subset"] else None, scene=SCENE,
               seconds={}, skipped=[])
    plan_dir = out / "_plans" / plan_key(s["plan"])
    plan_cmd = rigtwin("plan", *s["plan"], "--out", plan_dir, "--no-progress")
    pstamp = plan_dir / "stamp.json"
    if (plan_dir / "plan.json").exists() and pstamp.exists() and json.loads(pstamp.read_text()) == plan_cmd[1:]:
        rec["skipped"].append("plan")
    else:
        plan_dir.mkdir(parents=True, exist_ok=True)
        rec["seconds"]["plan"] = _run(plan_cmd, plan_dir / "log.txt")
        pstamp.write_text(json.dumps(plan_cmd[1:]))
    plan = json.loads((plan_dir / "plan.json").read_text())
    ids = pick_subset(plan, s["subset"])
    chosen = ids if ids is not None else [c["id"] for c in plan["configurations"]]
    el = {c["id"]: math.degrees(math.asin(max(-1.0, min(1.0, c["view_dir"][2])))) for c in plan["configurations"]}
    rec["n_configurations"] = len(chosen)
    rec["configuration_ids"] = chosen
    rec["view_elevations_deg"] = sorted({round(el[i], 1) for i in chosen})
    # before the capture: how many of them pass the photometric-stereo rules (the process stage
    # refines the heights by their shading when at least PS_DEFAULTS["min_observations"] do)
    byid = {c["id"]: c for c in plan["configurations"]}
    rec["photometric_configurations_planned"] = int(select_observations(
        [byid[i]["light_dir"] for i in chosen], [byid[i]["view_dir"] for i in chosen], PS_DEFAULTS).size)
    plan_sha = hashlib.sha256((plan_dir / "plan.json").read_bytes()).hexdigest()[:16]
    sim = rigtwin("simulate", "--scene", SCENE, "--plan", plan_dir, "--out", d / "session", "--scale", s["scale"],
                  "--spp", s["spp"], "--seed", s["seed"], "--no-progress")
    if ids is not None:
        sim += ["--configs", ",".join(map(str, ids))]
    proc = rigtwin("process", d / "session", "--out", d / "btf", "--no-progress")
    ev = rigtwin("evaluate", d / "session", d / "btf", "--json", d / "eval.json", "--no-progress")
    stages = [("simulate", sim, d / "session" / "journal.jsonl", [d / "session"]),
              ("process", proc, d / "btf" / "manifest.json", [d / "btf"]),
              ("evaluate", ev, d / "eval.json", [])]
    upstream = plan_sha
    redo = False
    for name, cmd, marker, clear in stages:
        key = _sha([upstream, [str(c) for c in cmd[1:]]])
        if not redo and marker.exists() and old.get(name) == key:
            rec["skipped"].append(name)
        else:
            redo = True
            for c in clear:   # a stage's folder is replaced whole (simulate refuses a finished session)
                if c.exists():
                    subprocess.run(["rm", "-rf", str(c)], check=True)
            log(f"[{s['name']}] {name} ...")
            rec["seconds"][name] = _run(cmd, d / "log.txt")
            stamps[name] = key
            stamps_path.write_text(json.dumps(stamps, indent=1))
            log(f"[{s['name']}] {name} {rec['seconds'][name]:.0f} s")
        upstream = key
    rec["commands"] = {"plan": " ".join(["rigtwin"] + [str(c) for c in plan_cmd[3:]]),
                       **{n: " ".join(["rigtwin"] + [str(c) for c in cmd[3:]]) for n, cmd, _m, _c in stages}}
    rec["eval_json"] = str((d / "eval.json").relative_to(out))
    rec["manifest"] = str((d / "btf" / "manifest.json").relative_to(out))
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="default out/geometry_holdout (out/geometry_replicates with --replicates)")
    ap.add_argument("--replicates", action="store_true",
                    help="the REPLICATES (designs of the set with another render seed) instead of SESSIONS")
    ap.add_argument("--only", default="", help="comma-separated session names (default: all)")
    ap.add_argument("--list", action="store_true", help="print the designs and exit")
    a = ap.parse_args(argv)
    sessions = REPLICATES if a.replicates else SESSIONS
    out = Path(a.out or ("out/geometry_replicates" if a.replicates else "out/geometry_holdout"))
    if not out.is_absolute():
        out = ROOT / out
    if a.list:
        for s in sessions:
            print(s["name"], s["scale"], s["spp"], s["seed"], " ".join(s["plan"]), s["subset"])
        return 0
    only = [x for x in a.only.split(",") if x]
    unknown = set(only) - {s["name"] for s in sessions}
    if unknown:
        raise SystemExit(f"unknown session(s): {sorted(unknown)}")
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "sessions.json"
    index = json.loads(index_path.read_text()) if index_path.exists() else {"scene": SCENE, "sessions": {}}
    for s in sessions:
        if only and s["name"] not in only:
            continue
        t0 = time.perf_counter()
        rec = run_session(s, out, log=lambda m: print(m, flush=True))
        rec["wall_s"] = time.perf_counter() - t0
        # another invocation (--only other sessions) may have written the index since: re-read it and
        # replace this session's record only; OUT/NAME/record.json keeps the record beside its outputs
        index = json.loads(index_path.read_text()) if index_path.exists() else index
        rec_path = out / s["name"] / "record.json"
        prev = index["sessions"].get(s["name"]) or (json.loads(rec_path.read_text()) if rec_path.exists() else {})
        # keep the stage times of an earlier run when this one skipped the stage
        rec["seconds"] = {**prev.get("seconds", {}), **rec["seconds"]} if set(rec["skipped"]) else rec["seconds"]
        rec["wall_s_stages"] = sum(v for k, v in rec["seconds"].items() if k != "plan")
        rec_path.write_text(json.dumps(rec, indent=1))
        index["sessions"][s["name"]] = rec
        index["order"] = [x["name"] for x in sessions if x["name"] in index["sessions"]]
        index_path.write_text(json.dumps(index, indent=1))
        print(f"[{s['name']}] done in {rec['wall_s']:.0f} s ({rec['n_configurations']} configurations; skipped "
              f"{rec['skipped'] or 'nothing'})", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
