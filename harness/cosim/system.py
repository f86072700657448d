"""System description: units, connections and communication steps, validated before a run.

A :class:`System` is a set of named units, connections ``"src_unit.output" -> "dst_unit.input"``,
a base step ``h`` and a communication step per unit that must be an integer multiple ``k * h`` of
it. :meth:`System.validate` checks everything the master relies on and raises one
:class:`ConfigError` listing every problem found (unknown unit or port with close-name
suggestions, physical-unit mismatch, an input driven twice, a step that is not a multiple of the
base step, ...), so that a bad configuration fails before the first step.

Inputs that no connection drives keep a constant value: the port's ``start`` unless
:meth:`System.fix` gives one.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from harness.cosim.unit import Port, Unit
from harness.errors import UserError

#: relative tolerance when checking that a communication step is k times the base step
_STEP_RTOL = 1e-9


class ConfigError(UserError):
    """A system (or port map) configuration that cannot run; the message says what and where."""


@dataclass(frozen=True)
class Connection:
    """``src_unit.src_port`` (an output) drives ``dst_unit.dst_port`` (an input)."""

    src_unit: str
    src_port: str
    dst_unit: str
    dst_port: str
    #: explicitly requested one-step delay (see harness.cosim.master: loop breaking)
    delayed: bool = False

    @property
    def src(self) -> str:
        return f"{self.src_unit}.{self.src_port}"

    @property
    def dst(self) -> str:
        return f"{self.dst_unit}.{self.dst_port}"

    def __str__(self) -> str:
        return f"{self.src} -> {self.dst}" + (" (delayed)" if self.delayed else "")


def normalize_unit(unit: str) -> str:
    """Spelling-insensitive physical unit: 'N·m', 'N*m', 'Nm' and 'N.m' compare equal."""
    u = unit.strip().replace("·", ".").replace("*", ".").replace(" ", "")
    aliases = {"Nm": "N.m", "1": "", "-": "", "rad/s2": "rad/s^2", "m/s2": "m/s^2"}
    return aliases.get(u, u)


def split_port(ref: str, what: str = "port") -> tuple[str, str]:
    """``"unit.port"`` -> ``("unit", "port")``; the port part may itself contain dots."""
    if not isinstance(ref, str) or "." not in ref:
        raise ConfigError(f"{what} {ref!r} must be written 'unit.port'")
    unit, port = ref.split(".", 1)
    if not unit or not port:
        raise ConfigError(f"{what} {ref!r} must be written 'unit.port'")
    return unit, port


def _suggest(name: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(candidates), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


class System:
    """Units + connections + rates. Build it, then the master validates and runs it.

    Parameters
    ----------
    units:
        the units; names must be unique.
    connections:
        ``("src_unit.output", "dst_unit.input")`` pairs or :class:`Connection` objects.
    base_step:
        the master's base step in seconds.
    steps:
        communication step per unit name (seconds); default: the unit's ``step_size`` or,
        when that is ``None``, the base step.
    """

    def __init__(
        self,
        units: Iterable[Unit],
        connections: Iterable[tuple[str, str] | Connection] = (),
        base_step: float = 1e-3,
        steps: Mapping[str, float] | None = None,
    ) -> None:
        self.units: dict[str, Unit] = {}
        self._problems: list[str] = []
        for u in units:
            name = getattr(u, "name", None)
            if not isinstance(name, str) or not name or "." in name:
                self._problems.append(f"unit {u!r} needs a non-empty name without '.'")
                continue
            if name in self.units:
                self._problems.append(f"two units are named {name!r}")
                continue
            self.units[name] = u
        self.base_step = float(base_step)
        self.steps: dict[str, float] = dict(steps or {})
        self.connections: list[Connection] = []
        self.fixed: dict[tuple[str, str], float] = {}
        for c in connections:
            if isinstance(c, Connection):
                self.connections.append(c)
            else:
                self.connect(*c)

    # -- building -------------------------------------------------------------------------
    def connect(self, src: str, dst: str, delayed: bool = False) -> Connection:
        """Connect output ``src`` ("unit.output") to input ``dst`` ("unit.input")."""
        su, sp = split_port(src, "connection source")
        du, dp = split_port(dst, "connection destination")
        c = Connection(su, sp, du, dp, delayed)
        self.connections.append(c)
        return c

    def fix(self, dst: str, value: float) -> None:
        """Hold the unconnected input ``dst`` ("unit.input") at a constant ``value``."""
        self.fixed[split_port(dst, "fixed input")] = float(value)

    # -- queries --------------------------------------------------------------------------
    def rate(self, unit: str) -> int:
        """Communication step of ``unit`` in base steps (valid after :meth:`validate`)."""
        return self._rates[unit]

    @property
    def rates(self) -> dict[str, int]:
        return dict(self._rates)

    def comm_step(self, unit: str) -> float:
        s = self.steps.get(unit)
        if s is None:
            s = getattr(self.units[unit], "step_size", None)
        return self.base_step if s is None else float(s)

    # -- validation -----------------------------------------------------------------------
    def validate(self) -> None:
        """Raise :class:`ConfigError` listing every problem; on success compute the rates."""
        problems = list(self._problems)
        h = self.base_step
        if not (math.isfinite(h) and h > 0):
            problems.append(f"base step must be a positive number of seconds, got {h!r}")
        for name in self.steps:
            if name not in self.units:
                hint = _suggest(name, self.units)
                problems.append(f"communication step given for unknown unit {name!r}{hint}")
        self._rates: dict[str, int] = {}
        for name in self.units:
            s = self.comm_step(name)
            if not (math.isfinite(s) and s > 0):
                problems.append(f"unit {name!r}: communication step must be positive, got {s!r}")
                continue
            if h > 0:
                k = round(s / h)
                if k < 1 or abs(k * h - s) > _STEP_RTOL * s:
                    problems.append(
                        f"unit {name!r}: communication step {s:g} s is not an integer multiple "
                        f"of the base step {h:g} s"
                    )
                else:
                    self._rates[name] = k
        driven: dict[tuple[str, str], Connection] = {}
        for c in self.connections:
            where = f"connection {c}"
            src = self._port(c.src_unit, c.src_port, "output", where, problems)
            dst = self._port(c.dst_unit, c.dst_port, "input", where, problems)
            key = (c.dst_unit, c.dst_port)
            if key in driven:
                problems.append(
                    f"input {c.dst} is driven twice: by {driven[key].src} and by {c.src}"
                )
            else:
                driven[key] = c
            if src is not None and dst is not None:
                if normalize_unit(src.unit) != normalize_unit(dst.unit):
                    problems.append(
                        f"{where}: unit mismatch, {c.src} is in {src.unit!r} "
                        f"but {c.dst} expects {dst.unit!r}"
                    )
        for u, p in self.fixed:
            self._port(u, p, "input", f"fixed input {u}.{p}", problems)
            if (u, p) in driven:
                problems.append(f"input {u}.{p} is both fixed and driven by {driven[(u, p)].src}")
        if problems:
            raise ConfigError("invalid system:\n  - " + "\n  - ".join(problems))

    def _port(
        self, unit: str, port: str, kind: str, where: str, problems: list[str]
    ) -> Port | None:
        u = self.units.get(unit)
        if u is None:
            problems.append(f"{where}: unknown unit {unit!r}{_suggest(unit, self.units)}")
            return None
        ports = u.outputs if kind == "output" else u.inputs
        for p in ports:
            if p.name == port:
                return p
        names = [p.name for p in ports]
        other = u.inputs if kind == "output" else u.outputs
        hint = _suggest(port, names)
        if not hint and any(p.name == port for p in other):
            hint = f" ({port!r} is an {'input' if kind == 'output' else 'output'} of {unit!r})"
        problems.append(f"{where}: unit {unit!r} has no {kind} {port!r}{hint}")
        return None
