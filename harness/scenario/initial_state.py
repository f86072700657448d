"""The scenario's initial pose and speed for a vehicle FMU that has no parameters for them.

A port map's ``[initial]`` section (:mod:`harness.fmi.portmap`) may say ``pose = "own"``: the
FMU starts from whatever pose it starts from, and :class:`PoseFrame` wraps the vehicle unit so
that the loop sees road-frame poses. The transform is the rigid motion (rotation + translation,
in the ISO 8855 x-y plane, after the port map's scale/offset) that takes the FMU's pose at t0
onto the scenario's initial pose::

    theta = psi_0 - psi_f(t0)
    [x]   [x_0]   [cos theta  -sin theta] [x_f - x_f(t0)]
    [y] = [y_0] + [sin theta   cos theta] [y_f - y_f(t0)]        psi = psi_f + theta

applied to the outputs ``x``, ``y``, ``psi`` at every step (speeds, yaw rate and accelerations
are body-frame quantities and unchanged).

``speed = "preroll"`` (needs ``pose = "own"``): before t0 the FMU runs alone for
``preroll_time`` s (default 20 s) from ``t0 - preroll_time``, wheels straight (``delta`` = 0),
its ``Fx`` from the scenario's kind of speed controller (:class:`harness.world.speed.SpeedUnit`,
PI on ``vx`` towards the scenario's initial speed, the vehicle's mass); at t0 the transform is
taken from wherever the car then is. A pre-roll that ends further than :data:`SPEED_TOLERANCE`
from the scenario's speed fails the run's initialization naming the reached speed and the
``preroll_time`` to raise.

One rule for contradictions (:func:`check_override`): a scenario override
(``[plant.Vehicle] <name> = ...``) of a variable the port map binds for the initial state (under
``[initial]``, or the ``x0, y0, psi0, vx0`` parameters through ``[parameters]`` aliases), named
by its alias or by the FMU's own name, is refused when its value differs from the scenario's
own (``ego.*``), naming both keys; an equal value is harmless and set once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.cosim.system import ConfigError
from harness.cosim.unit import Unit
from harness.fmi.portmap import LEGACY_INITIAL, InitialPlan, PortMapError
from harness.world.speed import SpeedUnit

#: where the scenario's own value of each initial-state quantity comes from
SCENARIO_SOURCE = {"x": "ego.s0 / ego.lateral_offset (the road's start pose)",
                   "y": "ego.s0 / ego.lateral_offset (the road's start pose)",
                   "psi": "ego.heading_error (+ the road's heading)", "speed": "ego.speed"}

#: |vx - v0| allowed at the end of a pre-roll (m/s): 1 % of v0 plus 0.05 m/s
SPEED_TOLERANCE = (0.01, 0.05)


class PoseFrame(Unit):
    """A vehicle unit whose ``x, y, psi`` outputs are mapped from its own frame to the road's."""

    def __init__(self, inner: Unit, x0: float, y0: float, psi0: float,
                 preroll: tuple[float, float, float] | None = None) -> None:
        """``preroll``: (duration s, target speed m/s, mass kg), or None."""
        self.inner = inner
        self.name, self.inputs, self.outputs = inner.name, inner.inputs, inner.outputs
        self.step_size = inner.step_size
        self.feedthrough = inner.feedthrough
        self.feedthrough_inputs = inner.feedthrough_inputs
        self.output_dependencies = inner.output_dependencies
        outs = [p.name for p in inner.outputs]
        ins = [p.name for p in inner.inputs]
        need_out = [n for n in ("x", "y", "psi", *(("vx",) if preroll else ())) if n not in outs]
        need_in = [n for n in (("Fx", "delta") if preroll else ()) if n not in ins]
        if need_out or need_in:
            pm = getattr(getattr(inner, "portmap", None), "where", "<identity port map>")
            fmu = Path(getattr(inner, "path", inner.name)).name
            need = [f"[{k}] {', '.join(v)}" for k, v in (("outputs", need_out),
                                                          ("inputs", need_in)) if v]
            raise PortMapError(f"does not fit {fmu} (unit {inner.name!r}): its [initial] pose = "
                               "\"own\" / speed = \"preroll\" need the map to bind "
                               f"{' and '.join(need)}", where=f"port map {pm}")
        self._ix = outs.index("x"), outs.index("y"), outs.index("psi")
        self._ins = ins
        self._target = (x0, y0, psi0)
        self.preroll = preroll
        self.transform: tuple[float, float, float, float, float] | None = None
        self.preroll_speed: float | None = None

    def __getattr__(self, name: str) -> Any:  # path, guid, warnings, ... of the FMU unit
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def kernel_refusal(self) -> str:
        return "its poses are transformed from the FMU's frame (pose = \"own\")"

    def initialize(self, t0: float) -> None:
        inner = self.inner
        if self.preroll is None:
            inner.initialize(t0)
        else:
            self._preroll(t0)
        y = inner.get_outputs()
        xf, yf, pf = (y[i] for i in self._ix)
        x0, y0, psi0 = self._target
        th = psi0 - pf
        self.transform = (xf, yf, math.cos(th), math.sin(th), th)

    def _preroll(self, t0: float) -> None:
        duration, v0, mass = self.preroll
        inner = self.inner
        h = inner.step_size or 1e-3
        n = max(1, round(duration / h))
        t = t0 - n * h
        inner.initialize(t)
        speed = SpeedUnit(v0, mass=mass, step_size=h)
        speed.initialize(t)
        u = [p.start for p in inner.inputs]
        i_fx, i_delta = self._ins.index("Fx"), self._ins.index("delta")
        i_vx = [p.name for p in inner.outputs].index("vx")
        u[i_delta] = 0.0
        for k in range(n):
            tk = t + k * h
            vx = inner.get_outputs()[i_vx]
            speed.set_inputs([vx, 500.0, 0.0, 0.0])
            speed.update(tk)
            u[i_fx] = speed.get_outputs()[0]
            inner.set_inputs(u)
            inner.step(tk, h)
            speed.step(tk, h)
        vx = inner.get_outputs()[i_vx]
        self.preroll_speed = vx
        tol = SPEED_TOLERANCE[0] * abs(v0) + SPEED_TOLERANCE[1]
        if not abs(vx - v0) <= tol:
            raise ConfigError(f"unit {inner.name!r}: the {duration:g} s pre-roll reached vx = "
                              f"{vx:.3f} m/s, not the scenario's {v0:g} m/s (tolerance "
                              f"{tol:.3g}); raise [initial] preroll_time in the port map")

    def set_inputs(self, values: Sequence[float]) -> None:
        self.inner.set_inputs(values)

    def update(self, t: float) -> None:
        self.inner.update(t)

    def get_outputs(self) -> Sequence[float]:
        y = list(self.inner.get_outputs())
        xf0, yf0, c, s, th = self.transform
        ix, iy, ip = self._ix
        dx, dy = y[ix] - xf0, y[iy] - yf0
        x0, y0, _ = self._target
        y[ix], y[iy], y[ip] = x0 + c * dx - s * dy, y0 + s * dx + c * dy, y[ip] + th
        return y

    def step(self, t: float, h: float) -> None:
        self.inner.step(t, h)

    def safe_state(self) -> None:
        self.inner.safe_state()

    def terminate(self) -> None:
        self.inner.terminate()


@dataclass(frozen=True)
class Bound:
    """One FMU variable the port map binds for the initial state."""

    key: str  # its key among the runner's values (InitialPlan.parameters)
    binding: str  # the port-map key that binds it, e.g. "[initial] x"
    source: str  # the scenario keys its value comes from


def bound_variables(plan: InitialPlan, aliases: Mapping[str, str],
                    portmap: str) -> dict[str, Bound]:
    """FMU variable -> :class:`Bound`, for each variable ``plan`` sets from the scenario."""
    legacy = {v: k for k, v in LEGACY_INITIAL.items()}
    if plan.legacy:
        return {aliases.get(n, n): Bound(n, f"[parameters] {n}" + (
            f" = {aliases[n]!r}" if n in aliases else " (the FMU's own parameter)"),
            SCENARIO_SOURCE[legacy[n]]) for n in LEGACY_INITIAL.values()}
    return {b.variable: Bound(b.variable, f"[initial] {k} = {{ variable = {b.variable!r} }}",
                              SCENARIO_SOURCE[k]) for k, b in plan.bindings.items()}


def check_override(where: str, name: str, var: str, override: Any, own: Mapping[str, float],
                   bound: Mapping[str, Bound], portmap: str) -> bool:
    """Is the override ``name`` (of FMU variable ``var``; a value or a scale, applied to the
    scenario's value) of an initial-state variable? Then it must agree with the scenario's own
    value (``own``: the runner's values), else a :class:`ScenarioError` names both keys.
    ``where``: ``<scenario>: plant.Vehicle``."""
    b = bound.get(var)
    if b is None:
        return False
    mine = own[b.key]
    value = override.apply(mine)
    if not math.isclose(value, mine, rel_tol=1e-12, abs_tol=1e-12):
        from harness.scenario.loader import ScenarioError

        via = f" (the map's alias of {var!r})" if name != var else ""
        raise ScenarioError(f"{where}.{name}: contradicts the scenario's own value: the port "
                            f"map {portmap} binds {b.binding}, which the runner sets to "
                            f"{mine:g} from {b.source}; this override{via} gives {value:g}: "
                            f"change {b.source.split(' (')[0]} instead, or drop "
                            f"{where.rsplit(': ', 1)[-1]}.{name}")
    return True
