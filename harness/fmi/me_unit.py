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

The whole communication step runs in C (``csrc/me_rhs.c``, compiled on first use like the
master's fast path): integration, right-hand side and root functions and the event handling
call the FMU through its own function pointers, so a step costs one call from Python. The C
step has the signatures of fmi2SetReal / fmi2GetReal / fmi2DoStep (with the unit's C state as
the component), so the master's fast-path kernel drives this unit like an FMI 2.0
co-simulation FMU when its port map is plain (FMI 2.0 and 3.0 Model Exchange FMUs alike).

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
co-simulation FMUs.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from harness.cosim.fast_path import KernelHandle, build_helper
from harness.cosim.system import ConfigError
from harness.fmi.fmu_unit import FmuError, FmuUnit
from harness.fmi.portmap import PortMap

SOURCE = Path(__file__).resolve().parent / "csrc" / "me_rhs.c"
SOLVERS = {"cvode": 0, "euler": 1, "rk4": 4}
#: a state event found by bisection (fixed-step solvers) is located to this (s), as in me_rhs.c
EVENT_TIME_TOLERANCE = 1e-10
#: event kinds in the log: 0 initial, then me_rhs.c's WHY_* codes
EVENT_KINDS = ("initial", "time", "state", "step")
_CALLS = {1: "SetTime", 2: "SetContinuousStates", 3: "GetDerivatives", 4: "GetEventIndicators",
          5: "CompletedIntegratorStep", 6: "EnterEventMode", 7: "discrete-state update",
          8: "EnterContinuousTimeMode", 9: "GetContinuousStates"}
_REASONS = {2: "asked to terminate the simulation", 3: "the events do not settle (more than 100 "
            "discrete-state updates in one event, or 100000 segments in one step)"}
_LOG = 64

_P, _I, _D, _L = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_long
_PD = ctypes.POINTER(ctypes.c_double)


class _MeFmu(ctypes.Structure):
    """Mirror of me_rhs.c's MeFmu (same order and types)."""

    _fields_ = [("comp", _P), ("set_time", _P), ("set_x", _P), ("get_dx", _P), ("get_z", _P),
                ("completed", _P), ("data", _P), ("nx", _I), ("nz", _I), ("fmi3", _I),
                ("status", _I), ("failed_call", _I), ("t_fail", _D), ("n_rhs", _L),
                ("cv_mem", _P), ("cv_y", _P), ("cv_reinit", _P), ("cv_set_stop", _P),
                ("cv_step", _P), ("cv_get_last", _P), ("cv_set_init", _P),
                ("set_real", _P), ("get_real", _P), ("enter_event", _P), ("discrete", _P),
                ("enter_ct", _P), ("get_x", _P), ("solver", _I), ("internal_step", _D),
                ("x", _PD), ("z_prev", _PD), ("z", _PD), ("work", _PD), ("x0", _PD), ("z0", _PD),
                ("last_in", _PD), ("n_in", _I), ("reinit", _I), ("next_defined", _I),
                ("next_time", _D), ("n_events", _L * 3), ("restarts", _L), ("reason", _I),
                ("cv_flag", _I), ("time", _D), ("log_t", _D * _LOG), ("log_kind", _I * _LOG),
                ("n_log", _L)]


_lib: Any = None


def _helpers() -> Any:
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(str(build_helper(SOURCE, "me_rhs")))
        ref = ctypes.POINTER(_MeFmu)
        lib.scmil_me_do_step.argtypes = [ref, _D, _D, _I]
        lib.scmil_me_event.argtypes = [ref, _D, _I, _I]
        lib.scmil_me_set_real.argtypes = [ref, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t, _PD]
        lib.scmil_me_get_real.argtypes = lib.scmil_me_set_real.argtypes
        for fn in (lib.scmil_me_do_step, lib.scmil_me_event, lib.scmil_me_set_real,
                   lib.scmil_me_get_real):
            fn.restype = _I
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
            raise ConfigError(f"{where}: solver must be one of {', '.join(SOLVERS)}, got "
                              f"{solver!r}")
        if not (isinstance(tolerance, float | int) and 0 < tolerance < 1):
            raise ConfigError(f"{where}: tolerance must be in (0, 1), got {tolerance!r}")
        if internal_step is not None and not (internal_step > 0 and math.isfinite(internal_step)):
            raise ConfigError(f"{where}: internal_step must be > 0, got {internal_step!r}")
        self.solver, self.tolerance, self.internal_step = solver, float(tolerance), internal_step
        md = self.model_description
        self.nx, self.nz = md.numberOfContinuousStates, md.numberOfEventIndicators
        self.needs_completed = bool(md.modelExchange.needsCompletedIntegratorStep)
        if self.fmi_version == "3.0":  # FMI 3.0 names and Boolean type (ports re-prepared)
            self._PREFIX, self._BOOL, self._INT_NAME = "fmi3", ctypes.c_bool, "Int32"
            self._REAL_NAME = "Float64"
            self._prepare_io(self.portmap, self._vars)
        self._cv: Any = None
        self._me: _MeFmu | None = None

    # -- what the C step did ------------------------------------------------------------------
    @property
    def events(self) -> dict[str, int]:
        """Events handled so far by kind."""
        n = self._me.n_events if self._me is not None else (0, 0, 0)
        return {"time": int(n[0]), "state": int(n[1]), "step": int(n[2])}

    @property
    def event_log(self) -> list[tuple[float, str]]:
        """(time, kind) of the first 64 events, the initial event iteration first."""
        me = self._me
        if me is None:
            return []
        return [(me.log_t[i], EVENT_KINDS[me.log_kind[i]]) for i in range(min(me.n_log, _LOG))]

    @property
    def n_rhs(self) -> int:
        return int(self._me.n_rhs) if self._me is not None else 0

    @property
    def restarts(self) -> int:
        return int(self._me.restarts) if self._me is not None else 0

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
            names = ("fmi2GetDerivatives", "fmi2SetReal", "fmi2GetReal", "fmi2NewDiscreteStates")
        else:
            from fmpy.fmi3 import FMU3Model

            from harness.fmi.fmu3_unit import instantiate3

            fmu = self._load(FMU3Model)
            f = fmu._functions
            comp = instantiate3(self, fmu, "fmi3InstantiateModelExchange")
            self._set_parameters()
            self._check("fmi3EnterInitializationMode", f["fmi3EnterInitializationMode"], comp,
                        True, self.tolerance, t0, False, 0.0)
            names = ("fmi3GetContinuousStateDerivatives", "fmi3SetFloat64", "fmi3GetFloat64",
                     "fmi3UpdateDiscreteStates")
        self._check(f"{p}ExitInitializationMode", f[f"{p}ExitInitializationMode"], comp)
        self._f = f
        nx, nz = max(1, self.nx), max(1, self.nz)
        arrays = self._arrays = {k: (_D * n)() for k, n in (
            ("x", nx), ("z_prev", nz), ("z", nz), ("work", 5 * nx), ("x0", nx), ("z0", nz),
            ("last_in", max(1, self._n_in_r)))}
        arrays["last_in"][:] = [math.nan] * len(arrays["last_in"])  # the first set is a change
        get_dx, set_real, get_real, discrete = (_addr(f[n]) for n in names)
        me = self._me = _MeFmu(
            comp.value if hasattr(comp, "value") else comp, _addr(f[f"{p}SetTime"]),
            _addr(f[f"{p}SetContinuousStates"]), get_dx, _addr(f[f"{p}GetEventIndicators"]),
            _addr(f[f"{p}CompletedIntegratorStep"]) if self.needs_completed else 0, 0,
            self.nx, self.nz, int(self.fmi_version == "3.0"))
        me.set_real, me.get_real, me.discrete = set_real, get_real, discrete
        me.enter_event, me.enter_ct = (_addr(f[f"{p}EnterEventMode"]),
                                       _addr(f[f"{p}EnterContinuousTimeMode"]))
        me.get_x = _addr(f[f"{p}GetContinuousStates"])
        me.solver, me.internal_step = SOLVERS[self.solver], self.internal_step or 0.0
        for k, arr in arrays.items():
            setattr(me, k, ctypes.cast(arr, _PD))
        me.n_in = self._n_in_r
        lib = self._lib = _helpers()
        self._me_ref = ctypes.byref(me)
        self._do_step = lib.scmil_me_do_step
        self._me_set, self._me_get = lib.scmil_me_set_real, lib.scmil_me_get_real
        if lib.scmil_me_event(self._me_ref, t0, 0, 0) > 1:  # initial event iteration
            raise self._fail(f"{p}ExitInitializationMode (initial event iteration)", 3)
        if self.solver == "cvode":
            import fmpy.sundials as sun

            self._cv = _CVode(self, sun, t0)

    def _fail(self, call: str, status: int) -> FmuError:
        """FmuUnit's error, with what the C step found (failing FMI call, CVode flag, ...)."""
        me = self._me
        if me is not None and me.reason:
            self._t = me.t_fail
            what = {1: f"{self._PREFIX}{_CALLS.get(me.failed_call, '?')} returned status "
                       f"{me.status}", 4: f"CVode failed with flag {me.cv_flag}"}.get(
                me.reason, _REASONS.get(me.reason, "?"))
            self.messages.append(f"[Model Exchange step] {what} at t = {me.t_fail:.9g} s")
            me.reason = 0
        return super()._fail(call, status)

    # -- unit interface ----------------------------------------------------------------------
    def kernel_capable(self) -> bool:
        """The C step has fmi2SetReal / fmi2GetReal / fmi2DoStep signatures (component = the
        unit's C state), so the fast path can drive it when the port map is plain."""
        return self._in_plain and self._out_plain

    def kernel_error(self, call: str, status: int) -> Exception:
        """The error for a call the fast path made through the C step (named as in Python)."""
        names = {"fmi2DoStep": "Model Exchange step",
                 "fmi2SetReal": f"{self._PREFIX}Set{self._REAL_NAME}",
                 "fmi2GetReal": f"{self._PREFIX}Get{self._REAL_NAME}"}
        return self._fail(names.get(call, call), status)

    def kernel_handle(self) -> KernelHandle:
        lib = self._lib
        return KernelHandle(ctypes.addressof(self._me), _addr(lib.scmil_me_set_real),
                            _addr(lib.scmil_me_get_real), _addr(lib.scmil_me_do_step),
                            self._in_vr_r, self._in_val_r, self._n_in_r, self._out_vr_r,
                            self._out_val_r, self._n_out_r)

    def set_inputs(self, values: Sequence[float]) -> None:
        if self._in_plain:
            self._in_val_r[:] = values
            st = self._me_set(self._me_ref, self._in_vr_r, self._n_in_r, self._in_val_r)
            if st > 1:
                raise self._fail(f"{self._PREFIX}Set{self._REAL_NAME}", st)
            return
        super().set_inputs(values)
        me = self._me
        if me.solver == 0 and not me.reinit:  # set around the change detection: restart
            me.reinit, me.restarts = 2, me.restarts + 1

    def get_outputs(self) -> Sequence[float]:
        if self._out_plain:
            st = self._me_get(self._me_ref, self._out_vr_r, self._n_out_r, self._out_val_r)
            if st > 1:
                raise self._fail(f"{self._PREFIX}Get{self._REAL_NAME}", st)
            return self._out_val_r[:]
        return super().get_outputs()

    def step(self, t: float, h: float) -> None:
        self._t = t
        st = self._do_step(self._me_ref, t, h, 1)
        if st > 1:
            raise self._fail("Model Exchange step", st)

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
        if unit.nx == 0:  # no states: one dummy state for CVode (root finding only)
            self.pabstol[0], self.py[0] = 1.0, 0.0
        for i in range(max(1, unit.nx)):
            self.pabstol[i] = (abs(self.pabstol[i]) or 1.0) * unit.tolerance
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
        ctypes.memmove(self.py, u._arrays["x"], 8 * u.nx)

    def free(self) -> None:
        """Release CVode, its vectors, matrix, linear solver and context (once per run)."""
        from fmpy.sundials.libraries import sundials_core as core

        self.sun.CVodeFree(ctypes.byref(_P(self.mem)))
        for fn, arg in ((core.SUNLinSolFree, self.LS), (core.SUNMatDestroy, self.A),
                        (core.N_VDestroy, self.y), (core.N_VDestroy, self.abstol)):
            fn.argtypes, fn.restype = [_P], None
            fn(ctypes.cast(arg, _P))
        core.SUNContext_Free.argtypes = [_P]
        core.SUNContext_Free(ctypes.byref(self.ctx))


def _ok(flag: int, call: str) -> None:
    if flag < 0:
        raise RuntimeError(f"SUNDIALS {call} failed with flag {flag}")
