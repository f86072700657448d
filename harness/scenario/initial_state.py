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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from harness.cosim.system import ConfigError
from harness.cosim.unit import Unit
from harness.world.speed import SpeedUnit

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
        need = [n for n in ("x", "y", "psi") if n not in outs]
        if preroll is not None:
            need += [n for n in ("vx",) if n not in outs]
            need += [f"input {n}" for n in ("Fx", "delta") if n not in ins]
        if need:
            raise ConfigError(f"unit {inner.name!r}: pose = \"own\" / speed = \"preroll\" need "
                              f"the port map to map {', '.join(need)}")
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
