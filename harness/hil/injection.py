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

Ranges (a fault that would inject nothing is refused): START 0 ... 1e6 s; DURATION 10 ms (one
wheel cycle: a shorter window may hold no frame) ... 1e6 s; counter-jump VALUE 1 ... 14
(4-bit counter: 15 would look stale, 16 like no fault at all; a jump up to the loop's
max_counter_delta - 1 is counted as lost frames); delay VALUE 1 ms ... 10 s; drop P > 0 ...
100 %.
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
#: s: latest start and longest duration of a fault
MAX_TIME = 1e6
#: values skipped by counter-jump (COUNTER_MODULO = 16)
JUMP_RANGE = (1, 14)
#: s: hold-back of delay
DELAY_RANGE = (0.001, 10.0)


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


def _time(text: str, spec: str, what: str, lo: float, hi: float) -> float:
    """A time of ``spec`` in s, inside [lo, hi] (``lo`` = 0: any start from 0 on)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*(ms|s)?\s*", text)
    if m is None:
        raise InjectError(f"{_short(text)!r} is not a time (e.g. 5s, 250ms)",
                          where=f"--inject {_short(spec)}")
    v = float(m.group(1)) * (1e-3 if m.group(2) == "ms" else 1.0)  # huge digit strings: inf
    if not (lo <= v <= hi):
        raise InjectError(f"{what} {_short(text.strip())} out of range: must be {_s(lo)} ... "
                          f"{_s(hi)}", where=f"--inject {_short(spec)}")
    return v


def _s(v: float) -> str:
    return f"{v * 1e3:g} ms" if 0 < v < 1 else f"{v:g} s"


def _short(text: str, n: int = 40) -> str:
    """``text`` as echoed in a message (a 10^80-digit value is not repeated in full)."""
    return text if len(text) <= n else f"{text[:n - 3]}..."


def parse_fault(spec: str) -> Fault:
    """One ``--inject`` value -> :class:`Fault` (``InjectError`` naming the spec if bad)."""
    where = f"--inject {_short(spec)}"
    head, at, when = spec.partition("@")
    kind, eq, value = head.strip().partition("=")
    if kind not in KINDS:
        raise InjectError(f"unknown fault kind {_short(kind)!r}; known: {', '.join(KINDS)}",
                          where=where)
    val: float | None = None
    if kind == "drop":
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*%\s*", value) if eq else None
        if m is None or not 0 < float(m.group(1)) <= 100:
            raise InjectError("drop needs a probability of more than 0 and at most 100 %, "
                              "e.g. drop=10%", where=where)
        val = float(m.group(1)) / 100
    elif kind == "delay":
        if not eq:
            raise InjectError("delay needs a time, e.g. delay=20ms@5s", where=where)
        val = _time(value, spec, "the delay", *DELAY_RANGE)
    elif kind == "counter-jump":
        digits = value.strip()
        if eq and not (digits.isascii() and digits.isdigit()):
            raise InjectError(f"counter-jump={_short(value)!r}: expected an integer",
                              where=where)
        lo, hi = JUMP_RANGE
        # compared as text first: no int of a 10^80-digit string, no float of a huge int
        if eq and (len(digits.lstrip("0")) > 3 or not lo <= int(digits) <= hi):
            raise InjectError(f"counter-jump={_short(digits)}: out of range, the jump must skip "
                              f"{lo} ... {hi} alive-counter values (4-bit counter)", where=where)
        val = float(int(digits)) if eq else 5.0
    elif eq:
        raise InjectError(f"{kind} takes no value", where=where)
    if not at:
        if kind != "drop":
            raise InjectError(f"{kind} needs a start time, e.g. {kind}@5s", where=where)
        return Fault(kind, 0.0, math.inf, val)
    start_text, plus, dur_text = when.partition("+")
    start = _time(start_text, spec, "the start", 0.0, MAX_TIME)
    duration = (_time(dur_text, spec, "the duration", _CYCLE, MAX_TIME) if plus
                else _DEFAULT_DURATION.get(kind, _CYCLE))
    return Fault(kind, start, duration, val)
