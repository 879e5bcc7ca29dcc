"""Camera, light and operator backends of the executor, each chosen by name (`CAMERAS`,
`LIGHTS`, `OPERATORS`).

The executor shoots a unit (a calibration stage or a configuration, twin.session) shot by shot:
it switches the light (light backend) when a shot's light differs from the previous one, asks
the camera for one shot, then moves the file the camera wrote into the session under the
session's name and writes its sidecar itself (twin.session.place_shot). While a backend waits it
calls `idle(until)`, which keeps the servo bus alive (reads feed the bus watchdog and reveal
faults) and raises when the operator stops the run. Times are virtual seconds of the executor's
clock (`time_scale` virtual seconds per real second).

Cameras (`shoot_one(unit, k, shot, t_start, idle) -> (path or None, t_end)`):
- `none`: dry run; waits each shot's exposure and overhead, writes nothing.
- `twin`: the digital twin's renderer and sensor model (twin.simulator.capture.render_unit), DNG; it also
  writes the session's truth/ (twin.simulator.capture.TruthWriter).
- `command`: a user command per shot, e.g. `gphoto2 --set-config shutterspeed={shutter}
  --set-config iso={iso} --capture-image-and-download --filename {out}/{unit}_{shot}.%C`;
  placeholders {config_id} {unit} {shot} {kind} {exposure_s} {shutter} {iso} {out}; {out} is a
  staging folder inside the session, and the command must leave exactly one raw file there
  (any name, any format LibRaw reads; a JPEG beside it is ignored). The template is split like a
  shell line (shlex, no shell): each word is one argument, a placeholder's value inserted as is.
  Placeholders take Python format specs, e.g. `{shot:02d}` or `{exposure_s:.4f}` ({config_id},
  {shot} are integers, {exposure_s} a float, the others text; a spec that does not fit the value
  is refused before the run). In the script of a shell (`sh -c SCRIPT`, also bash, dash, zsh,
  ksh) each placeholder is inserted quoted for that shell (shlex.quote), so a value such as a
  folder named `$(...)` is never run; a placeholder must therefore not stand inside the script's
  own quotes (refused). A non-zero exit, a timeout, a missing program or no file stops
  the run (CameraError naming the unit and shot).
Lights (`set(state, idle)`, state ceiling | led | off): `none` (nothing to switch: a rig switched
by hand), `twin` (the twin camera renders each shot under its light), `command` (a template with
{light}, e.g. `rig-lights {light}`).
Operators (`ask(stage, prompt) -> answer`): `yes` (answers every prompt: unattended runs and
tests), `script` (answers from a UTF-8 text file, one line per prompt), `prompt` (asks on the
terminal; `q` or Ctrl-D stops the run, resumably).
"""
from __future__ import annotations

import shlex
import string
import subprocess
import sys
import tempfile
import time
import unicodedata
from collections.abc import Mapping
from fractions import Fraction
from pathlib import Path

from twin.errors import HardwareError, RigTwinError
from twin.simulator.camera_settings import TwinCameraSettings
from twin.session import RAW_SUFFIXES
from twin.simulator.capture import TruthWriter, cached_context, render_unit, task_base
from twin.simulator.render import choose_variant
from twin.simulator.scene import DEFAULT_SCENE

PLACEHOLDERS = ("config_id", "unit", "shot", "kind", "exposure_s", "shutter", "iso", "out")
# a value of each placeholder's type, to check a format spec before the run
SAMPLES = {"config_id": 1, "unit": "c0001", "shot": 0, "kind": "primary", "exposure_s": 0.004, "shutter": "1/250",
           "iso": "100", "out": "/session/.incoming", "light": "led"}
SHELLS = ("sh", "bash", "dash", "zsh", "ksh", "ash", "mksh")  # `SHELL -c SCRIPT`: placeholders quoted
_FORMATTER = string.Formatter()
STDERR_TAIL = 300  # characters of a failed command's stderr quoted in the error
STAGING = ".incoming"  # the command camera's {out}, inside the session


class CameraError(RigTwinError):
    """A camera, light or operator backend that cannot be used as configured."""


class ShotError(CameraError, HardwareError):
    """A shot or light switch that failed (the command's exit code, a timeout, no file)."""


def shutter_text(exposure_s: float) -> str:
    """A shutter speed as cameras write it: '1/250' below 0.3 s, else seconds ('0.5', '15')."""
    if exposure_s < 0.3:
        return f"1/{round(1 / exposure_s)}"
    f = Fraction(exposure_s).limit_denominator(10)
    return f"{float(f):g}"


def unit_name(unit) -> str:
    return f"c{unit:04d}" if isinstance(unit, int) else str(unit["id"])


def _run_command(argv, what, timeout_s, idle):
    """Run one command (no shell), polling the bus while it runs; CameraError on failure."""
    with tempfile.TemporaryFile() as err:
        try:
            proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err)
        except OSError as e:
            raise CameraError(f"{what}: cannot start it ({e.strerror})") from None
        deadline = time.monotonic() + timeout_s
        try:
            while proc.poll() is None:
                if time.monotonic() > deadline:
                    raise ShotError(f"{what}: no exit within {timeout_s:g} s (killed)")
                idle(None)  # one bus poll; raises if the run is being stopped
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode:
            err.seek(0)
            tail = " ".join(err.read().decode(errors="replace").split())[-STDERR_TAIL:]  # one line
            raise ShotError(f"{what}: exit code {proc.returncode}" + (f" ({tail})" if tail else ""))


def _script_index(words):
    """Index of the word a shell runs as its script (`sh -c SCRIPT`, `bash -eu -c SCRIPT`), else None."""
    if Path(words[0]).name not in SHELLS:
        return None
    k = 1
    while k < len(words):
        w = words[k]
        if w in ("-o", "+o"):  # an option with its argument
            k += 2
            continue
        if len(w) < 2 or w[0] not in "-+" or w.startswith("--"):
            return None  # a script file or a long option: no -c before it
        if w[0] == "-" and "c" in w[1:]:
            return k + 1 if k + 1 < len(words) else None
        k += 1
    return None


def _unsafe_fields(script):
    """Placeholders of a shell script that its own quoting would break: inside '...' or "...",
    after a backslash or a `$`."""
    bad, state, i = [], None, 0
    while i < len(script):
        ch = script[i]
        if ch in "{}" and script[i + 1:i + 2] == ch:  # {{ or }}: a literal brace
            i += 2
            continue
        if ch == "{":
            j = script.index("}", i)
            if state or script[i - 1:i] in ("\\", "$"):
                bad.append(script[i:j + 1])
            i = j + 1
            continue
        if state == "'":
            state = None if ch == "'" else state
        elif ch == "\\":
            i += 1
        elif state == '"':
            state = None if ch == '"' else state
        elif ch in "'\"":
            state = ch
        i += 1
    return bad


def _template(command, placeholders, what):
    """The template's words, each placeholder checked against SAMPLES (name, conversion, format
    spec); with the index of a shell's script word (quoted insertion) or None."""
    try:
        words = shlex.split(command)
    except ValueError as e:
        raise CameraError(f"{what} {command!r}: {e}") from None
    if not words:
        raise CameraError(f"{what} is empty")
    known = ", ".join("{" + p + "}" for p in placeholders)
    for w in words:
        try:
            fields = [(f, c, sp) for _, f, sp, c in _FORMATTER.parse(w) if f is not None]
        except ValueError as e:  # a lone { or }
            raise CameraError(f"{what} {command!r}: {e} (write {{{{ and }}}} for literal braces; "
                              f"placeholders: {known})") from None
        for name, conv, spec in fields:
            field = "{" + name + (f"!{conv}" if conv else "") + (f":{spec}" if spec else "") + "}"
            if name not in placeholders:
                raise CameraError(f"{what} {command!r}: unknown placeholder {field} (known: {known})")
            if "{" in spec:
                raise CameraError(f"{what} {command!r}: placeholder {field}: nested fields are not supported")
            try:
                format(_FORMATTER.convert_field(SAMPLES[name], conv) if conv else SAMPLES[name], spec)
            except (ValueError, TypeError) as e:
                kind = {int: "an integer", float: "a number"}.get(type(SAMPLES[name]), "text")
                raise CameraError(f"{what} {command!r}: placeholder {field}: format spec {spec!r} does not fit "
                                  f"{{{name}}}, {kind} ({e})") from None
    script = _script_index(words)
    if script is not None and (bad := _unsafe_fields(words[script])):
        raise CameraError(f"{what} {command!r}: placeholder {bad[0]} stands inside the shell script's quotes "
                          "(or after \\ or $): remove them; each placeholder is inserted quoted for the shell")
    return words, script


def _fill(words, script, fields):
    """The argv of one call: each placeholder formatted, quoted for the shell in its script."""
    out = []
    for k, w in enumerate(words):
        parts = []
        for lit, name, spec, conv in _FORMATTER.parse(w):
            parts.append(lit)
            if name is not None:
                v = fields[name]
                text = format(_FORMATTER.convert_field(v, conv) if conv else v, spec)
                parts.append(shlex.quote(text) if k == script else text)
        out.append("".join(parts))
    return out


class DryRunCamera:
    """`none`: no camera; each shot takes its exposure and overhead."""

    def __init__(self, rig, out, clock, **_):
        self.overhead = rig.camera.shot_overhead_s
        self.download_s = rig.camera.download_s

    def shoot_one(self, unit, k, shot, t_start, idle, **_):
        t_end = t_start + shot["exposure_s"] + self.overhead
        idle(t_end)
        return None, t_end

    def close(self):
        pass


class TwinCamera:
    """`twin`: the digital twin's photos (twin.simulator.capture.render_unit: Mitsuba radiance + the 5DS R
    sensor model) of the scene, a unit's shots rendered at its first shot; the truth beside
    them. A shot takes its exposure and overhead (virtual s); the rendering and the truth are
    taken out of the executor's clock (Clock.exclude; `compute_s` sums them, real s), so the
    session's times are the rig's, comparable with the plan's timeline."""

    def __init__(self, rig, out, clock, twin: TwinCameraSettings | None = None, scene=None, iso=100.0, **_):
        if isinstance(twin, Mapping):  # {"scene": ..., and TwinCameraSettings' fields} (rigtwin validate's form)
            twin = dict(twin)
            scene = twin.pop("scene", None) or scene
        cam = TwinCameraSettings.from_dict(twin)
        scene_path = scene or DEFAULT_SCENE
        self.out, self.clock, self.rig = Path(out), clock, rig
        self.base = task_base(rig.source, scene_path, scale=cam.scale, spp=cam.spp, seed=cam.seed,
                              variant=choose_variant(cam.variant), iso=iso, stage_spp=cam.stage_spp)
        _, scene, _ = cached_context(rig.source, scene_path, self.base["scale"], iso)
        self.truth = TruthWriter(rig, scene, self.base["scale"], out, cam.truth_supersample,
                                 meta={k: self.base[k] for k in ("seed", "spp", "stage_spp", "variant", "iso")})
        self.overhead = rig.camera.shot_overhead_s
        self.download_s = rig.camera.download_s
        self.compute_s = 0.0
        self._files = {}

    def shoot_one(self, unit, k, shot, t_start, idle, q=None, shots=None, config=None, **_):
        idle(t_start)
        key = unit_name(unit)
        if k == 0 or key not in self._files:
            t0 = time.monotonic()
            # t_s: the session time the scene's imperfections (LED drift, creep) are taken at
            res = render_unit(dict(self.base, unit=unit, q=list(map(float, q)), shots=shots,
                                   staging=str(self.out / STAGING / key), t_s=float(t_start)))
            self._files = {key: res["files"]}
            imp = res.get("imperfections")
            self.truth.unit(unit, q, config, exposure=res.get("exposure"), q_true=imp["q_render"] if imp else None)
            # the twin's compute is no capture time: the virtual clock stands still over it (the
            # servos hold at rest meanwhile; the bus watchdog is off at the scales twin runs use)
            dt = time.monotonic() - t0
            self.compute_s += dt
            self.clock.exclude(dt)
        t_end = t_start + shot["exposure_s"] + self.overhead
        idle(t_end)
        return self._files[key][k], t_end

    def close(self):
        pass


class CommandCamera:
    """`command`: one user command per shot, its exit code and its file checked.

    template: the command line with placeholders; timeout_s: real seconds per shot."""

    def __init__(self, rig, out, clock, command=None, timeout_s: float = 120.0, iso=100.0, **_):
        if not command:
            raise CameraError("camera 'command' needs --command TEMPLATE, e.g. 'gphoto2 --set-config "
                              "shutterspeed={shutter} --capture-image-and-download --filename {out}/{unit}_{shot}.%C'")
        if not timeout_s > 0:
            raise CameraError(f"command timeout must be > 0 s, got {timeout_s}")
        self.words, self.script = _template(command, PLACEHOLDERS, "--command")
        self.staging = Path(out) / STAGING
        self.clock, self.timeout_s, self.iso = clock, float(timeout_s), float(iso)
        self.overhead = rig.camera.shot_overhead_s
        self.download_s = 0.0  # the command downloads the image itself

    def shoot_one(self, unit, k, shot, t_start, idle, **_):
        idle(t_start)
        self.staging.mkdir(parents=True, exist_ok=True)
        for p in self.staging.iterdir():  # a file left by a killed run is not this shot's
            p.unlink()
        fields = {"config_id": unit if isinstance(unit, int) else unit["id"], "unit": unit_name(unit), "shot": k,
                  "kind": shot["kind"], "exposure_s": shot["exposure_s"], "shutter": shutter_text(shot["exposure_s"]),
                  "iso": f"{self.iso:g}", "out": str(self.staging)}
        argv = _fill(self.words, self.script, fields)
        what = f"camera command of {unit_name(unit)}, shot {k} ({shot['kind']}): {shlex.join(argv)}"
        _run_command(argv, what, self.timeout_s, idle)
        raws = [p for p in self.staging.iterdir() if p.suffix.lower() in RAW_SUFFIXES]
        if not raws:
            others = sorted(p.name for p in self.staging.iterdir())
            raise ShotError(f"{what}: exited 0 but wrote no raw file in {self.staging}"
                              + (f" (only {', '.join(others)})" if others else ""))
        if len(raws) > 1:
            raise ShotError(f"{what}: wrote {len(raws)} raw files ({', '.join(sorted(p.name for p in raws))}); "
                              "expected one per shot")
        return raws[0], max(t_start + shot["exposure_s"] + self.overhead, self.clock.now())

    def close(self):
        pass


CAMERAS = {"none": DryRunCamera, "twin": TwinCamera, "command": CommandCamera}


class SubsetCamera:
    """A camera that shoots the calibration stages and the configurations in ``ids``; every other
    configuration is a dry stop (`none`: its exposures and overhead waited, nothing written). What
    `rigtwin validate` runs: the whole session's motion and timeline, its rendered subset shot."""

    def __init__(self, camera, dry, ids):
        self.camera, self.dry, self.ids = camera, dry, frozenset(int(i) for i in ids)
        self.download_s = camera.download_s

    def shoot_one(self, unit, k, shot, t_start, idle, **kw):
        if isinstance(unit, int) and unit not in self.ids:
            return self.dry.shoot_one(unit, k, shot, t_start, idle, **kw)
        return self.camera.shoot_one(unit, k, shot, t_start, idle, **kw)

    def close(self):
        self.camera.close()


def make_camera(name: str, rig, out, clock, **kw):
    if name not in CAMERAS:
        raise CameraError(f"unknown camera backend {name!r} (known: {', '.join(CAMERAS)})")
    return CAMERAS[name](rig, out, clock, **kw)


# -- lights -------------------------------------------------------------------------------------
class NoLight:
    """`none`: nothing to switch (the twin renders each light; or the lights are switched by hand)."""

    def __init__(self, *_, **__):
        pass

    def set(self, state, idle):
        pass


class CommandLight:
    """`command`: a user command per change of light, placeholder {light} (ceiling, led, off)."""

    def __init__(self, command=None, timeout_s: float = 30.0, **_):
        if not command:
            raise CameraError("light 'command' needs --light-command TEMPLATE, e.g. 'rig-lights {light}'")
        self.words, self.script = _template(command, ("light",), "--light-command")
        self.timeout_s = float(timeout_s)

    def set(self, state, idle):
        argv = _fill(self.words, self.script, {"light": state})
        _run_command(argv, f"light command for {state}: {shlex.join(argv)}", self.timeout_s, idle)


LIGHTS = {"none": NoLight, "twin": NoLight, "command": CommandLight}  # twin: the twin camera renders each light


def make_light(name: str, **kw):
    if name not in LIGHTS:
        raise CameraError(f"unknown light backend {name!r} (known: {', '.join(LIGHTS)})")
    return LIGHTS[name](**kw)


# -- operators ----------------------------------------------------------------------------------
class OperatorStop(KeyboardInterrupt):
    """The operator asked to stop at a prompt: the run stops safely, resumably."""


class YesOperator:
    """`yes`: every prompt answered 'done' (unattended runs, tests)."""

    def __init__(self, **_):
        pass

    def ask(self, stage, prompt):
        return "done (--yes)"


class ScriptOperator:
    """`script`: answers from a file, one line per prompt in order; 'stop' stops the run."""

    def __init__(self, script=None, **_):
        try:
            data = Path(script).read_bytes()
        except (OSError, TypeError) as e:
            raise CameraError(f"--operator-script {script}: cannot read ({getattr(e, 'strerror', e)})") from None
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as e:
            raise CameraError(f"--operator-script {script}: not a text file (byte {e.start} is not UTF-8); "
                              "write one answer per line") from None
        ctl = next((k for k, ch in enumerate(text) if unicodedata.category(ch) == "Cc" and ch not in "\t\n\r"), None)
        if ctl is not None:
            raise CameraError(f"--operator-script {script}: not a text file (control character "
                              f"{text[ctl]!r} at character {ctl}); write one answer per line")
        self.lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        self.k = 0

    def ask(self, stage, prompt):
        if self.k >= len(self.lines):
            raise CameraError(f"--operator-script: no answer left for the prompt of stage {stage['id']}")
        ans = self.lines[self.k]
        self.k += 1
        if ans.lower() == "stop":
            raise OperatorStop(f"the operator script stopped the run at stage {stage['id']}")
        return ans


class PromptOperator:
    """`prompt`: asks on the terminal; Enter when done, 'q' to stop (resumably)."""

    def __init__(self, **_):
        if not sys.stdin.isatty():
            raise CameraError("the calibration stages need an operator: run on a terminal, or pass --yes "
                              "or --operator-script FILE")

    def ask(self, stage, prompt):
        try:
            ans = input(f"\n[{stage['id']}] {prompt}. Enter when done, q to stop: ").strip()
        except EOFError:  # Ctrl-D (or the terminal went away): as q
            print(file=sys.stderr)  # end the prompt's line before the run's one-line message
            raise OperatorStop(f"the operator stopped the run at stage {stage['id']} (end of input, Ctrl-D)") from None
        if ans.lower() in ("q", "quit", "stop"):
            raise OperatorStop(f"the operator stopped the run at stage {stage['id']}")
        return ans or "done"


OPERATORS = {"yes": YesOperator, "script": ScriptOperator, "prompt": PromptOperator}


def make_operator(name: str, **kw):
    if name not in OPERATORS:
        raise CameraError(f"unknown operator {name!r} (known: {', '.join(OPERATORS)})")
    return OPERATORS[name](**kw)
