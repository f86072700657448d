"""Numbers for people: ``human(5.658e-05, "s")`` is ``"56.6 µs"``, not ``"5.658e-05 s"``.

Times below 0.1 s take the prefix that puts them between 1 and 1000 (ms, µs, ns); longer
times stay in seconds (``"12.36 s"`` reads better than ``"12360 ms"``). Other units keep
their unit and get at most ``digits`` significant digits, in plain notation while that stays
short. :func:`human_text` rewrites the times inside an already formatted text (a verdict's
"measured" or "limit" string) the same way and leaves everything else as it is.
"""

from __future__ import annotations

import math
import re

_TIME_PREFIXES = ((1.0, "s"), (1e-3, "ms"), (1e-6, "µs"), (1e-9, "ns"))
#: a number followed by the unit "s" on its own ("0.0015 s", "5.4e-05 s"; not "m/s", "rad/s")
_SECONDS = re.compile(r"(?<![\w.])(-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?) s(?![\w/²³])")


def number(value: float, digits: int = 4) -> str:
    """``value`` with at most ``digits`` significant digits, trailing zeros dropped; plain
    notation for 1e-3 <= |value| < 1e6 (and 0), else ``1.1e-13``."""
    if not math.isfinite(value):
        return "—" if math.isnan(value) else ("∞" if value > 0 else "−∞")
    if value == 0:
        return "0"
    mag = abs(value)
    if 1e-3 <= mag < 1e6:
        decimals = max(digits - 1 - math.floor(math.log10(mag)), 0)
        text = f"{value:.{decimals}f}"
        return text.rstrip("0").rstrip(".") if "." in text else text
    return f"{value:.{digits - 1}g}".replace("e-0", "e-").replace("e+0", "e+")


def human(value: float | int | None, unit: str = "", digits: int = 3) -> str:
    """``value`` in ``unit`` as a reader wants it: a time below 0.1 s in ms / µs / ns."""
    if value is None:
        return "—"
    v = float(value)
    if unit == "s" and math.isfinite(v) and 0 < abs(v) < 0.1:
        for scale, prefix in _TIME_PREFIXES[1:]:
            if abs(v) >= scale or scale == _TIME_PREFIXES[-1][0]:
                return f"{number(v / scale, digits)} {prefix}"
    text = number(v, max(digits, 4))
    return f"{text} {unit}" if unit else text


def human_text(text: str) -> str:
    """Every ``<number> s`` in ``text`` below 0.1 s rewritten by :func:`human`; the rest of the
    text unchanged ("< 0.0015 s" -> "< 1.5 ms", "0.00 – 28.00 s" stays)."""
    def sub(m: re.Match[str]) -> str:
        v = float(m.group(1))
        return human(v, "s") if 0 < abs(v) < 0.1 else m.group(0)

    return _SECONDS.sub(sub, text)
