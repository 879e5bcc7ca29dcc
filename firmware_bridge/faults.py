"""Faults injected into the emulated servos (firmware_bridge.emulator): their kinds and the
parsed form, `FaultSpec.parse("late:id=1,delay_ms=50")`; `id` omitted = every servo:
  noreply   status packets are lost (the servo still executes)   [every=N | p=P, after_s]
  late      status packets delayed by delay_ms (real ms)          [delay_ms, every | p, after_s]
  crc       status packets sent with a corrupted CRC              [every | p, after_s]
  overload, overheat, shock, voltage, encoder
            Hardware Error Status bit set at after_s; alert bit in every status packet; torque
            off if the bit is in Shutdown(63) (default: overload, shock, overheat)  [after_s]
  powerloss power cut at after_s: RAM back to factory values, torque off, multi-turn position
            lost (Present Position reset within one revolution), mute for off_s  [after_s, off_s]
  stuck     from after_s the output shaft no longer moves; the profile (Position
            Trajectory) goes on, so a following error builds up  [after_s]
Probabilistic faults (p=...) draw from the `rng` given to the Emulator (a seeded
numpy Generator); none is created implicitly.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from twin.errors import RigTwinError

HW_FAULT_BITS = {"voltage": 0, "overheat": 2, "encoder": 3, "shock": 4, "overload": 5}
COMM_FAULTS = ("noreply", "late", "crc")
FAULT_KINDS = COMM_FAULTS + tuple(HW_FAULT_BITS) + ("powerloss", "stuck")
_FAULT_KEYS = {"noreply": {"id", "after_s", "every", "p"}, "late": {"id", "after_s", "every", "p", "delay_ms"},
               "crc": {"id", "after_s", "every", "p"}, "powerloss": {"id", "after_s", "off_s"},
               "stuck": {"id", "after_s"}, **{k: {"id", "after_s"} for k in HW_FAULT_BITS}}


class EmulatorError(RigTwinError):
    """Bad emulator set-up: unknown model, bad fault specification, duplicate id."""


@dataclass(frozen=True)
class FaultSpec:
    """One injected fault; see the module docstring for the kinds and their keys.
    Times in virtual seconds (after_s, off_s), delay_ms in real milliseconds."""
    kind: str
    id: int | None = None
    after_s: float = 0.0
    every: int = 1
    p: float | None = None
    delay_ms: float = 0.0
    off_s: float = 0.0

    @classmethod
    def parse(cls, text: str) -> "FaultSpec":
        """'kind[:key=value,...]', e.g. 'crc:id=3,every=5' or 'powerloss:after_s=2'."""
        kind, _, rest = text.strip().partition(":")
        if kind not in FAULT_KINDS:
            raise EmulatorError(f"fault {text!r}: unknown kind {kind!r} (expected one of {', '.join(FAULT_KINDS)})")
        kw = {}
        for part in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, val = part.partition("=")
            if not eq or key not in _FAULT_KEYS[kind]:
                raise EmulatorError(f"fault {text!r}: {part!r} is not one of "
                                    f"{', '.join(sorted(k + '=' for k in _FAULT_KEYS[kind]))}")
            try:
                kw[key] = int(val) if key in ("id", "every") else float(val)
            except ValueError:
                raise EmulatorError(f"fault {text!r}: {key} must be a number, got {val!r}") from None
        if kind == "late" and "delay_ms" not in kw:
            raise EmulatorError(f"fault {text!r}: late needs delay_ms=...")
        return cls(kind, **kw).check(text)

    def check(self, text: str | None = None) -> "FaultSpec":
        name = text or self.kind
        if self.kind not in FAULT_KINDS:
            raise EmulatorError(f"fault {name!r}: unknown kind")
        if self.every < 1:
            raise EmulatorError(f"fault {name!r}: every must be >= 1")
        if self.p is not None and not 0.0 <= self.p <= 1.0:
            raise EmulatorError(f"fault {name!r}: p must lie in [0, 1]")
        if min(self.after_s, self.delay_ms, self.off_s) < 0:
            raise EmulatorError(f"fault {name!r}: times must be >= 0")
        return self

    def __str__(self):
        keys = [f"{f.name}={getattr(self, f.name):g}" for f in fields(self)[1:]
                if getattr(self, f.name) not in (None, f.default) and f.name in _FAULT_KEYS[self.kind]]
        return self.kind + (":" + ",".join(keys) if keys else "")
