"""The pipeline's view of a session (twin.session layout): what was shot, checked against what
produced it, from the session's own records only (session.json, its plan copy, journal.jsonl).

``read_session_input(SESSION_DIR)`` returns the rig, the physical description and the work
list: every journaled calibration stage and configuration with its shot files, in shooting order.
It refuses, naming the stage, configuration or file: a journaled shot that is missing or whose
size changed, a record with fewer shots than its stage or configuration takes, shots on disk of
a configuration the journal does not hold (a run stopped during it; ``skip_incomplete``
leaves those out with a warning instead), a rig or physical description other than the
session's, and a session without the calibration stages processing needs.
"""
from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

from twin.errors import RigTwinError
from twin.session import JOURNAL, SESSION, configuration_shots, read_plan_copy, session_sha256, stage_shots

REQUIRED_STAGES = ("intrinsics", "colorchecker", "spectralon")


class SessionInputError(RigTwinError):
    """A session that processing cannot trust as it is."""


@dataclass
class Unit:
    id: object  # configuration id (int) or stage id (str)
    kind: str  # 'configuration' or the stage kind
    joints: list  # commanded (the plan's)
    joints_reached: list
    shots: list  # [{file (absolute), kind, light, exposure_s, iso}]

    def files(self, kind=None) -> list:
        return [s["file"] for s in self.shots if kind is None or s["kind"] == kind]


@dataclass
class SessionInput:
    dir: Path
    sha256: str
    plan: dict
    rig: object
    physical: object
    stages: list = field(default_factory=list)  # Unit, calibration stages in shooting order
    configurations: list = field(default_factory=list)  # Unit, in shooting order
    skipped: list = field(default_factory=list)  # one-line reasons

    def stage_units(self, kind) -> list:
        return [u for u in self.stages if u.kind == kind]


def _load_json(path, what):
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SessionInputError(f"{path}: missing; is {Path(path).parent} a session folder "
                                "(rigtwin run / rigtwin simulate --out)?") from None
    except ValueError as e:
        raise SessionInputError(f"{path}: not valid JSON ({e})") from None


def read_session_input(session_dir, *, rig=None, physical=None, skip_incomplete=False, configs=None,
                       log=None) -> SessionInput:
    """The session's work list (module docstring). rig / physical: paths overriding the session's
    own (their sha256 must match what the session recorded); configs: configuration ids to keep."""
    from twin.journal import read_journal
    from twin.planner.physical import load_physical
    from twin.planner.rig import load_rig

    log = log or (lambda m: print(m, file=sys.stderr))
    d = Path(session_dir).resolve()
    meta = _load_json(d / SESSION, "session")
    plan, plan_sha = read_plan_copy(d)
    if meta.get("plan_sha256") != plan_sha:
        raise SessionInputError(f"{d / 'plan.json'}: sha256 {plan_sha[:12]} is not the plan the session shot "
                                f"({str(meta.get('plan_sha256'))[:12]}, session.json)")
    def described(kind, given, loader):
        """The session's rig or physical description (or the one given), checked by sha256."""
        path = given or meta.get(f"{kind}_path")
        if not path:
            raise SessionInputError(f"{d / SESSION}: no {kind}_path (pass --{kind})")
        obj = loader(path)
        want = meta.get(f"{kind}_sha256")
        if want is not None and obj.sha256 != want:
            raise SessionInputError(f"{path}: not the {kind} description the session was shot with (sha256 "
                                    f"{obj.sha256[:12]}, session.json {str(want)[:12]})")
        return obj

    rig_obj, phys = described("rig", rig, load_rig), described("physical", physical, load_physical)
    records, _ = read_journal(d / JOURNAL)
    stages = {s["id"]: s for s in plan.get("calibration_stages", [])}
    cfgs = {c["id"]: c for c in plan["configurations"]}
    out = SessionInput(d, session_sha256(d), plan, rig_obj, phys)
    cshots = configuration_shots(rig_obj)
    for rec in records:
        rid = rec["id"]
        if isinstance(rid, str):
            st = stages.get(rid)
            if st is None:
                raise SessionInputError(f"{d / JOURNAL}: stage {rid!r} is not in the session's plan")
            what, kind, want, joints = f"calibration stage {rid}", st["kind"], stage_shots(st), st["joints"]
        else:
            c = cfgs.get(rid)
            if c is None:
                raise SessionInputError(f"{d / JOURNAL}: configuration {rid} is not in the session's plan")
            if configs is not None and rid not in configs:
                continue
            what, kind, want, joints = f"configuration {rid}", "configuration", cshots, c["joints"]
        shots = rec["shots"]
        if len(shots) != len(want):
            raise SessionInputError(f"{what}: the journal lists {len(shots)} shots, the {kind} takes {len(want)}")
        files = []
        for s, w in zip(shots, want):
            f = s.get("file")
            if not f:
                raise SessionInputError(f"{what}: shot {s.get('kind')} has no file (a dry run's journal: "
                                        "--camera none shoots nothing)")
            p = d / f
            if not p.is_file():
                raise SessionInputError(f"{what}: {p} is in the journal but not on disk")
            if s.get("bytes") is not None and p.stat().st_size != s["bytes"]:
                raise SessionInputError(f"{what}: {p} has {p.stat().st_size} bytes, the journal recorded "
                                        f"{s['bytes']}: changed after it was shot")
            files.append(dict(s, file=str(p), kind=w["kind"]))
        unit = Unit(rid, kind, joints, rec.get("joints_reached"), files)
        (out.configurations if kind == "configuration" else out.stages).append(unit)
    # shots of configurations the journal does not hold: a run stopped during them
    done = {u.id for u in out.configurations} | {r["id"] for r in records if isinstance(r["id"], int)}
    orphans = {}
    for p in (d / "raw").glob("c*_*"):
        m = re.match(r"c(\d{4})_", p.name)
        if m and p.suffix.lower() != ".json" and int(m.group(1)) not in done:
            orphans.setdefault(int(m.group(1)), []).append(p.name)
    for cid, names in sorted(orphans.items()):
        if configs is not None and cid not in configs:
            continue
        msg = (f"configuration {cid}: {len(names)} of {len(cshots)} shots on disk but not in the journal "
               "(the run stopped during it)")
        if not skip_incomplete:
            raise SessionInputError(f"{msg}: resume the run (rigtwin run --resume) or pass --skip-incomplete")
        out.skipped.append(msg)
        log(f"warning: {msg}: skipped")
    for kind in REQUIRED_STAGES:
        if not out.stage_units(kind):
            raise SessionInputError(f"{d}: no {kind} stage in the journal (the plan's calibration_stages "
                                    f"must include it and the run must have shot it)")
    if configs is not None:
        missing = sorted(set(configs) - {u.id for u in out.configurations})
        if missing:
            raise SessionInputError(f"configurations {missing} are not completed in {d / JOURNAL}")
    if not out.configurations:
        raise SessionInputError(f"{d / JOURNAL}: no completed configuration")
    return out
