"""Model Exchange FMUs (FMI 2.0 and 3.0) as co-simulation units: the harness integrates them.

The unit's communication step is the scenario's; inside a step the inputs are held (as a
co-simulation FMU holds them) and the unit integrates the FMU's continuous states with

- ``solver="cvode"`` (default): CVode (BDF, dense Newton, FMPy's bundled SUNDIALS) at relative
  tolerance ``tolerance`` and absolute tolerance ``tolerance`` x the states' nominal values,
  with CVode's root finding on the event indicators; or
- ``solver="rk4"`` / ``"euler"``: classical RK4 / explicit Euler with a fixed sub-step of at most
  ``internal_step`` (default: the communication step, i.e. one sub-step per step); a state
  event is located by bisection of the sub-step in which an indicator changed sign, to
  :data:`EVENT_TIME_TOLERANCE`.

The right-hand side and root functions run in C (``csrc/me_rhs.c``, compiled on first use like
the master's fast path): they call the FMU's SetTime / SetContinuousStates / GetDerivatives /
GetEventIndicators through its own function pointers, so an evaluation costs no Python.

Events, as FMI 2.0 / 3.0 describe them for an importer:

- **time events**: the next event time the FMU reports (NewDiscreteStates / UpdateDiscreteStates)
  ends an integration segment exactly there, also inside a communication step;
- **state events**: an event indicator changing sign (CVode root or bisection) ends a segment
  at the crossing;
- **step events**: CompletedIntegratorStep (only if the FMU needs it) after every fixed sub-step,
  and after every return of CVode (communication point or event: CVode's internal steps are
  not surfaced);
- at each event: EnterEventMode, the discrete-state iteration until no further update is needed
  (a terminate request raises :class:`FmuError`), EnterContinuousTimeMode, the states re-read
  when the FMU says they changed, and the integrator restarted.

A change of any input between steps is a discontinuity of the right-hand side, so CVode is
restarted at a communication point whenever an input changed (the fixed-step methods have no
history). Errors are :class:`FmuError` naming the FMU, the FMI call and the time, as for
co-simulation FMUs. The master's C fast path does not drive this unit.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from harness.cosim.fast_path import build_helper
from harness.fmi.fmu_unit import FmuError, FmuUnit
from harness.fmi.portmap import PortMap

SOURCE = Path(__file__).resolve().parent / "csrc" / "me_rhs.c"
SOLVERS = ("cvode", "rk4", "euler")
#: a state event found by bisection (fixed-step solvers) is located to this (s)
EVENT_TIME_TOLERANCE = 1e-10
#: most discrete-state updates one event may need before the FMU is considered stuck
MAX_EVENT_ITERATIONS = 100
_CALLS = {1: "SetTime", 2: "SetContinuousStates", 3: "GetDerivatives", 4: "GetEventIndicators",
          5: "CompletedIntegratorStep"}

_P, _I, _D = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
_PD = ctypes.POINTER(ctypes.c_double)


class _MeFmu(ctypes.Structure):
    _fields_ = [("comp", _P), ("set_time", _P), ("set_x", _P), ("get_dx", _P), ("get_z", _P),
                ("completed", _P), ("data", _P), ("nx", _I), ("nz", _I), ("fmi3", _I),
                ("status", _I), ("failed_call", _I), ("t_fail", _D), ("n_rhs", ctypes.c_long),
                ("cv_mem", _P), ("cv_y", _P), ("cv_reinit", _P), ("cv_set_stop", _P),
                ("cv_step", _P), ("cv_get_last", _P), ("cv_set_init", _P)]


_lib: Any = None


def _helpers() -> Any:
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(str(build_helper(SOURCE, "me_rhs")))
        lib.scmil_me_fixed.argtypes = [ctypes.POINTER(_MeFmu), _I, _D, _D, ctypes.c_long, _PD,
                                       _PD, _PD, _PD, ctypes.POINTER(_I)]
        lib.scmil_me_fixed.restype = ctypes.c_long
        lib.scmil_me_cvode.argtypes = [ctypes.POINTER(_MeFmu), _D, _D, _I, _PD, _PD]
        lib.scmil_me_cvode.restype = _I
        _lib = lib
    return _lib


def _addr(fn: Any) -> int:
    return ctypes.cast(fn, _P).value or 0


class MeUnit(FmuUnit):
    """A Model Exchange FMU (FMI 2.0 or 3.0) integrated by the harness; the first six
    arguments are :class:`FmuUnit`'s, the rest choose the integration (module docstring)."""

    INTERFACE = "me"
    FMI_VERSIONS = ("2.0", "3.0")

    def __init__(
        self,
        path: str | Path,
        name: str | None = None,
        portmap: PortMap | str | Path | None = None,
        parameters: Mapping[str, float] | None = None,
        step_size: float | None = None,
        logging_on: bool = False,
        *,
        solver: str = "cvode",
        tolerance: float = 1e-6,
        internal_step: float | None = None,
    ) -> None:
        super().__init__(path, name, portmap, parameters, step_size, logging_on)
        where = f"FMU {self.path.name} (unit {self.name!r})"
        if solver not in SOLVERS:
            raise FmuError(f"{where}: solver must be one of {', '.join(SOLVERS)}, got {solver!r}",
                           self.name, "configure", None, 3)
        if not (tolerance > 0 and math.isfinite(tolerance)):
            raise FmuError(f"{where}: tolerance must be > 0, got {tolerance!r}", self.name,
                           "configure", None, 3)
        if internal_step is not None and not (internal_step > 0 and math.isfinite(internal_step)):
            raise FmuError(f"{where}: internal_step must be > 0, got {internal_step!r}", self.name,
                           "configure", None, 3)
        self.solver, self.tolerance, self.internal_step = solver, tolerance, internal_step
        md = self.model_description
        self.nx, self.nz = md.numberOfContinuousStates, md.numberOfEventIndicators
        self.needs_completed = bool(md.modelExchange.needsCompletedIntegratorStep)
        if self.fmi_version == "3.0":  # FMI 3.0 names and Boolean type (ports re-prepared)
            self._PREFIX, self._BOOL, self._INT_NAME = "fmi3", ctypes.c_bool, "Int32"
            self._prepare_io(self.portmap, self._vars)
        #: statistics: events handled, right-hand-side evaluations, integrator restarts
        self.events = {"time": 0, "state": 0, "step": 0}
        self.restarts = 0
        #: (time, "initial" | "time" | "state" | "step") of every event handled
        self.event_log: list[tuple[float, str]] = []
        self._cv: Any = None
        self._inputs_changed = False

    def kernel_capable(self) -> bool:
        return False  # the fast path's kernel drives FMI 2.0 co-simulation FMUs only

    @property
    def n_rhs(self) -> int:
        return int(self._me.n_rhs) if getattr(self, "_me", None) is not None else 0

    # -- opening ------------------------------------------------------------------------------
    def _open(self, t0: float) -> None:
        p = self._PREFIX
        if self.fmi_version == "2.0":
            from fmpy.fmi2 import FMU2Model

            fmu = self._load(FMU2Model)
            f = fmu._functions
            comp = self._instantiate2(fmu, "fmi2Instantiate")
            self._check("fmi2SetupExperiment", f["fmi2SetupExperiment"], comp, 1,
                        self.tolerance, t0, 0, 0.0)
            self._set_parameters()
            self._check("fmi2EnterInitializationMode", f["fmi2EnterInitializationMode"], comp)
            get_dx = f["fmi2GetDerivatives"]
        else:
            from fmpy.fmi3 import FMU3Model

            from harness.fmi.fmu3_unit import instantiate3

            fmu = self._load(FMU3Model)
            f = fmu._functions
            comp = instantiate3(self, fmu, "fmi3InstantiateModelExchange")
            self._set_parameters()
            self._check("fmi3EnterInitializationMode", f["fmi3EnterInitializationMode"], comp,
                        True, self.tolerance, t0, False, 0.0)
            get_dx = f["fmi3GetContinuousStateDerivatives"]
        self._f = f
        self._check(f"{p}ExitInitializationMode", f[f"{p}ExitInitializationMode"], comp)
        self._x = (_D * max(1, self.nx))()
        self._z = (_D * max(1, self.nz))()
        self._z_prev = (_D * max(1, self.nz))()
        self._work = (_D * (5 * max(1, self.nx)))()
        self._last_in: list[float] | None = None
        self._me = _MeFmu(
            comp.value if hasattr(comp, "value") else comp, _addr(f[f"{p}SetTime"]),
            _addr(f[f"{p}SetContinuousStates"]), _addr(get_dx), _addr(f[f"{p}GetEventIndicators"]),
            _addr(f[f"{p}CompletedIntegratorStep"]) if self.needs_completed else 0, 0,
            self.nx, self.nz, int(self.fmi_version == "3.0"), 0, 0, 0.0, 0)
        self._lib = _helpers()
        self._advance = self._advance_cvode if self.solver == "cvode" else self._advance_fixed
        self._me_ref = ctypes.byref(self._me)
        self._cvode = self._lib.scmil_me_cvode
        self._tret = _D()
        self._tret_ref = ctypes.byref(self._tret)
        self._reinit = 1
        self._event(t0, enter=False)  # the initial event iteration, then continuous-time mode

    # -- events ---------------------------------------------------------------------------------
    def _event(self, t: float, reason: str = "initial", enter: bool = True) -> None:
        """Event mode at ``t``: discrete-state iteration, back to continuous time, restart."""
        p, f, comp = self._PREFIX, self._f, self._comp
        self._t = t
        self.event_log.append((t, reason))
        if enter:
            self._check(f"{p}EnterEventMode", f[f"{p}EnterEventMode"], comp)
        changed = False
        for _ in range(MAX_EVENT_ITERATIONS):
            if p == "fmi2":
                from fmpy.fmi2 import fmi2EventInfo

                info = fmi2EventInfo()
                self._check("fmi2NewDiscreteStates", f["fmi2NewDiscreteStates"], comp,
                            ctypes.byref(info))
                again, terminate = info.newDiscreteStatesNeeded, info.terminateSimulation
                changed |= bool(info.valuesOfContinuousStatesChanged)
                next_defined, next_time = info.nextEventTimeDefined, info.nextEventTime
            else:
                flags = [ctypes.c_bool() for _ in range(5)]
                nt = _D()
                self._check("fmi3UpdateDiscreteStates", f["fmi3UpdateDiscreteStates"], comp,
                            *(ctypes.byref(b) for b in flags), ctypes.byref(nt))
                again, terminate, _nominals, values, next_defined = (b.value for b in flags)
                changed |= values
                next_time = nt.value
            if terminate:
                self._state = "error"
                raise FmuError(f"FMU {self.name!r} ({self.path.name}): asked to terminate the "
                               f"simulation at t = {t:.6g} s (event update)", self.name,
                               f"{p}{'NewDiscreteStates' if p == 'fmi2' else 'UpdateDiscreteStates'}",
                               t, 3)
            if not again:
                break
        else:
            raise FmuError(f"FMU {self.name!r} ({self.path.name}): the event iteration at "
                           f"t = {t:.6g} s did not settle in {MAX_EVENT_ITERATIONS} updates",
                           self.name, f"{p}NewDiscreteStates", t, 3)
        self._next_event = float(next_time) if next_defined else None
        self._check(f"{p}EnterContinuousTimeMode", f[f"{p}EnterContinuousTimeMode"], comp)
        if changed or enter is False:
            self._check(f"{p}GetContinuousStates", f[f"{p}GetContinuousStates"], comp, self._x,
                        self.nx)
        self._restart(t)

    def _restart(self, t: float) -> None:
        """(Re)start the integrator at ``t`` from the current states."""
        self.restarts += 1
        p, f, comp = self._PREFIX, self._f, self._comp
        self._check(f"{p}SetTime", f[f"{p}SetTime"], comp, t)
        self._check(f"{p}SetContinuousStates", f[f"{p}SetContinuousStates"], comp, self._x,
                    self.nx)
        if self.nz:
            self._check(f"{p}GetEventIndicators", f[f"{p}GetEventIndicators"], comp,
                        self._z_prev, self.nz)
        if self.solver == "cvode":
            self._cvode_restart(t)

    def _c_failed(self, what: str) -> FmuError:
        me = self._me
        if me.status > 1:
            self._t = me.t_fail
            return self._fail(f"{self._PREFIX}{_CALLS.get(me.failed_call, '?')}", me.status)
        return FmuError(f"FMU {self.name!r} ({self.path.name}): {what} at t = {self._t:.6g} s",
                        self.name, what, self._t, 3)

    def _step_event(self, t: float) -> bool:
        """CompletedIntegratorStep (if the FMU needs it): True when it asks for an event."""
        if not self.needs_completed:
            return False
        p = self._PREFIX
        b = ctypes.c_int if p == "fmi2" else ctypes.c_bool
        enter, term = b(), b()
        self._check(f"{p}CompletedIntegratorStep", self._f[f"{p}CompletedIntegratorStep"],
                    self._comp, True, ctypes.byref(enter), ctypes.byref(term))
        if term.value:
            raise FmuError(f"FMU {self.name!r} ({self.path.name}): asked to terminate the "
                           f"simulation at t = {t:.6g} s (completed integrator step)",
                           self.name, f"{p}CompletedIntegratorStep", t, 3)
        return bool(enter.value)

    # -- CVode ---------------------------------------------------------------------------------
    def _cvode_restart(self, t: float) -> None:
        if self._cv is None:
            import fmpy.sundials as sun

            self._cv = _CVode(self, sun, t)
        self._reinit = 1  # done by the next segment's C call

    def _advance_cvode(self, t: float, t_stop: float, span: float) -> tuple[float, str | None]:
        """CVode from ``t`` to ``t_stop`` or the first root (one C call: restart if due,
        integrate, FMU left at the point reached)."""
        flag = self._cvode(self._me_ref, t, t_stop, self._reinit, self._x, self._tret_ref)
        self._reinit = 0
        if flag < 0:
            raise self._c_failed(f"CVode failed (flag {flag})")
        if flag == 2:  # CV_ROOT_RETURN
            self.events["state"] += 1
            return self._tret.value, "state"
        return self._tret.value, None

    # -- fixed step ------------------------------------------------------------------------------
    def _advance_fixed(self, t: float, t_stop: float, span: float) -> tuple[float, str | None]:
        """Sub-steps from ``t`` to ``t_stop`` (``span`` = their distance, given exactly by the
        caller: a whole communication step is ``h``, not ``(t + h) - t``)."""
        lib, me = self._lib, ctypes.byref(self._me)
        method = 4 if self.solver == "rk4" else 1
        hmax = self.internal_step or span
        n = max(1, math.ceil(span / hmax - 1e-9))
        dt = span / n
        why = _I()
        k = lib.scmil_me_fixed(me, method, t, dt, n, self._x, self._work, self._z_prev, self._z,
                               ctypes.byref(why))
        if k < 0:
            raise self._c_failed("fixed-step integration")
        if why.value == 0:
            return t_stop, None
        if why.value in (2, 3):
            if why.value == 3:
                raise FmuError(f"FMU {self.name!r} ({self.path.name}): asked to terminate the "
                               f"simulation at t = {t + k * dt:.6g} s", self.name,
                               f"{self._PREFIX}CompletedIntegratorStep", t + k * dt, 3)
            self.events["step"] += 1
            return t + k * dt, "step"
        # an indicator changed sign in sub-step k: bisect it, end the segment just after
        t0 = t + k * dt
        x0, z0 = self._x[:], self._z_prev[:]
        lo, hi = 0.0, dt
        while hi - lo > EVENT_TIME_TOLERANCE:
            mid = 0.5 * (lo + hi)
            self._x[:], self._z_prev[:] = x0, z0
            if lib.scmil_me_fixed(me, method, t0, mid, 1, self._x, self._work, self._z_prev,
                                  self._z, ctypes.byref(why)) < 0:
                raise self._c_failed("event location")
            lo, hi = (lo, mid) if why.value == 1 else (mid, hi)
        self._x[:] = x0
        nz, self._me.nz = self._me.nz, 0  # the step across the crossing, indicators not checked
        try:
            if lib.scmil_me_fixed(me, method, t0, hi, 1, self._x, self._work, self._z_prev,
                                  self._z, ctypes.byref(why)) < 0:
                raise self._c_failed("event location")
        finally:
            self._me.nz = nz
        self.events["state"] += 1
        return t0 + hi, "state"

    # -- unit interface ----------------------------------------------------------------------
    def set_inputs(self, values: Sequence[float]) -> None:
        super().set_inputs(values)
        vals = list(values)
        if vals != self._last_in:
            self._inputs_changed = self._last_in is not None
            self._last_in = vals

    def step(self, t: float, h: float) -> None:
        self._t = t
        if self._inputs_changed:
            self._inputs_changed = False
            self._reinit = 2  # a jump of the right-hand side: no CVode history across it
            self.restarts += 1
        t_end = t + h
        eps = 1e-12 * (1.0 + abs(t_end))
        te = self._next_event
        if te is None or te > t_end + eps:  # no time event due in this step: one segment
            time, why = self._advance(t, t_end, h)
            if why is None and not (self.needs_completed and self._step_event(time)):
                return
            if why is None:
                self.events["step"] += 1
            self._event(time, why or "step")
        else:
            time = t
        while time < t_end - eps:
            te = self._next_event
            t_stop = te if te is not None and te < t_end - eps else t_end
            time, why = self._advance(time, t_stop, t_stop - time)
            self._t = time
            if why is None and self._step_event(time):
                why = "step"
                self.events["step"] += 1
            time_event = te is not None and time >= te - eps
            if time_event:
                self.events["time"] += 1
            if why is not None or time_event:
                self._event(time, "time" if time_event else why)

    def terminate(self) -> None:
        if self._cv is not None:
            self._cv.free()
            self._cv = None
        super().terminate()


class _CVode:
    """CVode on the FMU's states with the C right-hand side and root functions."""

    def __init__(self, unit: MeUnit, sun: Any, t0: float) -> None:
        from fmpy.sundials.libraries import sundials_core, sundials_cvode

        self.unit, self.sun = unit, sun
        nx = max(1, unit.nx)
        self.ctx = sun.SUNContext()
        _ok(sun.SUNContext_Create(sun.SUN_COMM_NULL, ctypes.byref(self.ctx)), "SUNContext_Create")
        self.y = sun.N_VNew_Serial(nx, self.ctx)
        self.abstol = sun.N_VNew_Serial(nx, self.ctx)
        self.py, self.pabstol = sun.NV_DATA_S(self.y), sun.NV_DATA_S(self.abstol)
        unit._me.data = _addr(sundials_core.N_VGetArrayPointer)
        self._copy_in()
        p, f = unit._PREFIX, unit._f
        unit._check(f"{p}GetNominalsOfContinuousStates", f[f"{p}GetNominalsOfContinuousStates"],
                    unit._comp, self.pabstol, unit.nx)
        for i in range(unit.nx):
            self.pabstol[i] = abs(self.pabstol[i]) * unit.tolerance
        self.mem = sun.CVodeCreate(sun.CV_BDF, self.ctx)
        lib = unit._lib
        self.rhs = sun.CVRhsFn(_addr(lib.scmil_me_rhs))
        self.roots = sun.CVRootFn(_addr(lib.scmil_me_roots))
        _ok(sun.CVodeInit(self.mem, self.rhs, t0, self.y), "CVodeInit")
        _ok(sun.CVodeSVtolerances(self.mem, unit.tolerance, self.abstol), "CVodeSVtolerances")
        _ok(sun.CVodeRootInit(self.mem, unit.nz, self.roots), "CVodeRootInit")
        self.A = sun.SUNDenseMatrix(nx, nx, self.ctx)
        self.LS = sun.SUNLinSol_Dense(self.y, self.A, self.ctx)
        _ok(sun.CVodeSetLinearSolver(self.mem, self.LS, self.A), "CVodeSetLinearSolver")
        _ok(sun.CVodeSetMaxNumSteps(self.mem, 100000), "CVodeSetMaxNumSteps")
        _ok(sun.CVodeSetNoInactiveRootWarn(self.mem), "CVodeSetNoInactiveRootWarn")
        set_ud = sundials_cvode.CVodeSetUserData
        set_ud.argtypes, set_ud.restype = [_P, _P], _I
        _ok(set_ud(self.mem, ctypes.addressof(unit._me)), "CVodeSetUserData")
        me = unit._me
        me.cv_mem, me.cv_y = self.mem, ctypes.cast(self.y, _P).value
        me.cv_reinit = _addr(sundials_cvode.CVodeReInit)
        me.cv_set_stop = _addr(sundials_cvode.CVodeSetStopTime)
        me.cv_step = _addr(sundials_cvode.CVode)
        me.cv_get_last = _addr(sundials_cvode.CVodeGetLastStep)
        me.cv_set_init = _addr(sundials_cvode.CVodeSetInitStep)

    def _copy_in(self) -> None:
        u = self.unit
        ctypes.memmove(self.py, u._x, 8 * u.nx)

    def free(self) -> None:
        self.sun.CVodeFree(ctypes.byref(_P(self.mem)))


def _ok(flag: int, call: str) -> None:
    if flag < 0:
        raise RuntimeError(f"SUNDIALS {call} failed with flag {flag}")
