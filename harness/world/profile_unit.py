"""Input profiles: a Python unit whose outputs are time series read from a CSV file.

CSV format: a header row whose first column is ``time`` (s, strictly increasing) and whose other
columns are signal names (``T_driver``, ``T_assist``, ``Fx``, ...); one row per breakpoint;
``#`` starts a comment line. Between breakpoints values are interpolated linearly
(``interp="linear"``) or held from the last breakpoint (``interp="hold"``); before the first and
after the last breakpoint the end values are held. A malformed file raises
:class:`ProfileError` naming the file, line and column.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from harness.cosim.unit import Port, PythonUnit
from harness.errors import UserError
from harness.inputs import read_text


class ProfileError(UserError):
    """A malformed profile file; the message names file, line and column."""


#: units of the signals a profile usually drives (canonical names); others are dimensionless
KNOWN_UNITS: dict[str, str] = {
    "T_driver": "N.m",
    "T_assist": "N.m",
    "Fx": "N",
    "delta": "rad",
    "theta": "rad",
    "theta_ref": "rad",
    "Fyf": "N",
    "vx": "m/s",
}


def read_profile_csv(path: str | Path) -> tuple[list[float], dict[str, list[float]]]:
    """Read a profile CSV: returns breakpoint times and one value list per column."""
    path = Path(path)
    text = read_text(path, "profile CSV", ProfileError)
    reader = csv.reader(text.splitlines())
    try:
        rows = [
            (i, r)
            for i, r in enumerate(reader, start=1)
            if r and not r[0].lstrip().startswith("#") and any(c.strip() for c in r)
        ]
    except csv.Error as e:  # e.g. a stray quote swallowing the rest of the file
        raise ProfileError(f"{path}:{reader.line_num}: malformed CSV: {e}") from None
    if not rows:
        raise ProfileError(f"{path}: empty profile (need a header 'time,<signal>,...')")
    hline, header = rows[0]
    header = [h.strip() for h in header]
    if header[0] != "time":
        raise ProfileError(f"{path}:{hline}: column 1 must be 'time', found {header[0]!r}")
    for j, h in enumerate(header[1:], start=2):
        if not h.isidentifier():
            raise ProfileError(f"{path}:{hline}: column {j} has an invalid signal name {h!r}")
        if h in header[: j - 1]:
            raise ProfileError(f"{path}:{hline}: column {j} repeats signal {h!r}")
    if len(rows) < 2:
        raise ProfileError(f"{path}: no data rows after the header")
    times: list[float] = []
    cols: dict[str, list[float]] = {h: [] for h in header[1:]}
    for line, r in rows[1:]:
        if len(r) != len(header):
            raise ProfileError(f"{path}:{line}: {len(r)} columns, the header has {len(header)}")
        vals = []
        for j, cell in enumerate(r):
            try:
                v = float(cell)
            except ValueError:
                raise ProfileError(
                    f"{path}:{line}: column {j + 1} ({header[j]}): {cell.strip()!r} is not a number"
                ) from None
            if not math.isfinite(v):
                raise ProfileError(
                    f"{path}:{line}: column {j + 1} ({header[j]}): value {cell.strip()!r} "
                    "is not finite"
                )
            vals.append(v)
        if times and vals[0] <= times[-1]:
            raise ProfileError(
                f"{path}:{line}: column 1 (time): {vals[0]:g} does not increase "
                f"(previous {times[-1]:g})"
            )
        times.append(vals[0])
        for h, v in zip(header[1:], vals[1:], strict=True):
            cols[h].append(v)
    return times, cols


def piecewise_linear(points: Sequence[tuple[float, float]], t: float) -> float:
    """Value at ``t`` of breakpoints ``[(t0, v0), (t1, v1), ...]`` (increasing times): linear
    between them, held before the first and after the last."""
    if t <= points[0][0]:
        return points[0][1]
    for (t0, v0), (t1, v1) in zip(points, points[1:], strict=False):
        if t <= t1:
            return v0 + (v1 - v0) * (t - t0) / (t1 - t0)
    return points[-1][1]


class ProfileUnit(PythonUnit):
    """Outputs ``columns`` as functions of time (no inputs, no feedthrough)."""

    feedthrough = False

    def __init__(
        self,
        name: str,
        times: Sequence[float],
        columns: Mapping[str, Sequence[float]],
        interp: str = "linear",
        units: Mapping[str, str] | None = None,
    ) -> None:
        if interp not in ("linear", "hold"):
            raise ValueError(f"profile {name!r}: interp must be 'linear' or 'hold', not {interp!r}")
        if len(times) < 1 or any(b <= a for a, b in zip(times, times[1:], strict=False)):
            raise ValueError(f"profile {name!r}: times must be non-empty and strictly increasing")
        units = {**KNOWN_UNITS, **(units or {})}
        self.inputs = ()
        self.outputs = tuple(Port(c, units.get(c, ""), float(v[0])) for c, v in columns.items())
        self._t = [float(x) for x in times]
        self._cols = [[float(x) for x in v] for v in columns.values()]
        for c, v in zip(columns, self._cols, strict=True):
            if len(v) != len(self._t):
                raise ValueError(f"profile {name!r}: column {c!r} length differs from times")
        self._linear = interp == "linear"
        super().__init__(name)

    @classmethod
    def from_csv(
        cls, path: str | Path, name: str = "profile", interp: str = "linear"
    ) -> ProfileUnit:
        times, cols = read_profile_csv(path)
        return cls(name, times, cols, interp)

    def values_at(self, t: float) -> list[float]:
        ts = self._t
        i = bisect.bisect_right(ts, t) - 1
        if i < 0:
            return [c[0] for c in self._cols]
        if i >= len(ts) - 1 or not self._linear:
            return [c[i] for c in self._cols]
        w = (t - ts[i]) / (ts[i + 1] - ts[i])
        return [c[i] + w * (c[i + 1] - c[i]) for c in self._cols]

    def update(self, t: float) -> None:
        self._vals = self.values_at(t)

    def initialize(self, t0: float) -> None:
        self.update(t0)

    def get_outputs(self) -> Sequence[float]:
        return self._vals
