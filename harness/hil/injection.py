"""``scmil wheel --inject SPEC``: faults the wheel emulator puts on its frames.

``SPEC`` = ``KIND[=VALUE]@START[+DURATION]`` (times in s or ms: ``5s``, ``5``, ``250ms``), or
``drop=P%`` alone (the whole run). START / DURATION are wheel time (which starts with the first
command frame, i.e. with the loop's t = 0). Kinds and what the loop's supervision reports:

==============  ====================================================  ====================
kind            the wheel                                             loop sees
==============  ====================================================  ====================
crc             corrupts the CRC byte (default one frame per ID)      crc
counter-jump    skips VALUE (default 5) alive-counter values          counter jump
stale           repeats the previous alive counter                    stale
dlc             sends the frames one byte short                       dlc
silence         sends nothing for DURATION (default: for ever)        timeout
delay=20ms      holds every frame back by VALUE for DURATION (0.5 s)  timeout (at the onset)
drop=10%        drops each frame with probability P (seeded)          lost frames / timeout
error-frame     sends one error frame (as an interface reports one)   bus error (logged)
==============  ====================================================  ====================
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from harness.errors import UserError


class InjectError(UserError):
    """A fault specification that cannot be parsed."""


#: spec kind -> WheelSimulator fault kind (None: handled by the wheel node itself)
KINDS = {"crc": "corrupt_crc", "counter-jump": "counter_jump", "stale": "freeze_counter",
         "dlc": "wrong_dlc", "silence": "drop", "delay": None, "drop": None,
         "error-frame": None}
_DEFAULT_DURATION = {"silence": math.inf, "delay": 0.5}
_CYCLE = 0.01


@dataclass(frozen=True)
class Fault:
    kind: str  # a key of KINDS
    start: float
    duration: float
    value: float | None = None  # counter-jump: values skipped; delay: s; drop: probability

    @property
    def end(self) -> float:
        return self.start + self.duration

    def active(self, t: float) -> bool:
        return self.start - 1e-9 <= t < self.end - 1e-9


def _time(text: str, spec: str) -> float:
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(ms|s)?\s*", text)
    if m is None:
        raise InjectError(f"{text!r} is not a time (e.g. 5s, 250ms)", where=f"--inject {spec}")
    return float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)


def parse_fault(spec: str) -> Fault:
    """One ``--inject`` value -> :class:`Fault` (``InjectError`` naming the spec if bad)."""
    where = f"--inject {spec}"
    head, at, when = spec.partition("@")
    kind, eq, value = head.strip().partition("=")
    if kind not in KINDS:
        raise InjectError(f"unknown fault kind {kind!r}; known: {', '.join(KINDS)}", where=where)
    val: float | None = None
    if kind == "drop":
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*%\s*", value) if eq else None
        if m is None or not 0 < float(m.group(1)) <= 100:
            raise InjectError("drop needs a probability, e.g. drop=10%", where=where)
        val = float(m.group(1)) / 100
    elif kind == "delay":
        if not eq:
            raise InjectError("delay needs a time, e.g. delay=20ms@5s", where=where)
        val = _time(value, spec)
    elif kind == "counter-jump":
        val = float(int(value)) if eq and value.strip().isdigit() else 5.0
        if eq and not value.strip().isdigit():
            raise InjectError(f"counter-jump={value!r}: expected an integer", where=where)
    elif eq:
        raise InjectError(f"{kind} takes no value", where=where)
    if not at:
        if kind != "drop":
            raise InjectError(f"{kind} needs a start time, e.g. {kind}@5s", where=where)
        return Fault(kind, 0.0, math.inf, val)
    start_text, plus, dur_text = when.partition("+")
    start = _time(start_text, spec)
    duration = _time(dur_text, spec) if plus else _DEFAULT_DURATION.get(kind, _CYCLE)
    if duration <= 0:
        raise InjectError("the duration must be > 0", where=where)
    return Fault(kind, start, duration, val)
