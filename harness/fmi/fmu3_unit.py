"""FMI 3.0 co-simulation FMUs as harness units, driven through FMPy's low-level FMU3Slave.

Everything but opening and stepping is :class:`~harness.fmi.fmu_unit.FmuUnit`'s: archive
check, port map (units from the FMI 3.0 ``UnitDefinitions``, as FMPy reads them), parameters,
ModelStructure feedthrough, batched I/O and :class:`FmuError`. Float64 variables are the
harness's reals, Int32 its integers, Boolean its 0/1 signals; other FMI 3.0 types (Float32,
Int8..UInt64, String, Binary, clocks) are refused by the port map.

The FMU is instantiated with ``eventModeUsed = false`` and ``earlyReturnAllowed = false``: the
harness steps on a fixed grid and has no event mode for co-simulation FMUs. So ``fmi3DoStep``
must come back at the end of the step; a step that returns early, asks for event handling or
asks to terminate the simulation raises :class:`FmuError` saying so (with the time the FMU
reached). The master's C fast path only drives FMI 2.0 units: this unit is never
``kernel_capable``.
"""

from __future__ import annotations

import ctypes
from typing import Any

from fmpy.fmi3 import FMU3Slave

from harness.fmi.fmu_unit import _STATUS, FmuError, FmuUnit

_c_bool, _c_double = ctypes.c_bool, ctypes.c_double


def _log_target(unit: FmuUnit) -> Any:
    """An FMI 3.0 logMessage callback for ``unit`` (FMI 3.0 messages come formatted)."""

    def log_message(env: Any, status: int, category: bytes, message: bytes) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        unit.messages.append(f"[{label}] {text}")
        level = 20 if status == 0 else 30 if status <= 2 else 40
        unit.logger.log(level, "%s: [%s] %s", unit.name, label, text)

    return log_message


def bind_fmi3(unit: FmuUnit, f: Any) -> None:
    """Setters/getters with FmuUnit's (instance, vr, n, values) signature: FMI 3.0 adds
    nValues, which equals n (no arrays)."""

    def with_n(fn: Any) -> Any:
        return lambda c, vr, n, v: fn(c, vr, n, v, n)

    unit._setReal, unit._getReal = with_n(f["fmi3SetFloat64"]), with_n(f["fmi3GetFloat64"])
    unit._setInteger, unit._getInteger = with_n(f["fmi3SetInt32"]), with_n(f["fmi3GetInt32"])
    unit._setBoolean, unit._getBoolean = with_n(f["fmi3SetBoolean"]), with_n(f["fmi3GetBoolean"])


def instantiate3(unit: FmuUnit, fmu: Any, call: str, **kwargs: Any) -> Any:
    """Instantiate an FMI 3.0 FMU (FMU3Slave / FMU3Model) for ``unit``; returns the instance."""
    try:
        fmu.instantiate(loggingOn=unit.logging_on, logMessage=_log_target(unit), **kwargs)
    except Exception as e:
        raise unit._fail(call, 3) from e
    unit._state = "instantiated"
    unit._comp = fmu.component
    bind_fmi3(unit, fmu._functions)
    return unit._comp


class Fmu3Unit(FmuUnit):
    """An FMI 3.0 co-simulation FMU as a unit; same constructor as :class:`FmuUnit`."""

    INTERFACE = "cs"
    FMI_VERSIONS = ("3.0",)
    _PREFIX = "fmi3"
    _BOOL = ctypes.c_bool
    _INT_NAME = "Int32"
    _REAL_NAME = "Float64"

    def kernel_capable(self) -> bool:
        return False  # the fast path's kernel makes FMI 2.0 calls

    def _open(self, t0: float) -> None:
        fmu = self._load(FMU3Slave)
        f = fmu._functions
        comp = instantiate3(self, fmu, "fmi3InstantiateCoSimulation",
                            eventModeUsed=False, earlyReturnAllowed=False)
        self._doStep3 = f["fmi3DoStep"]
        self._flags = (_c_bool(), _c_bool(), _c_bool(), _c_double())
        self._flag_refs = tuple(ctypes.byref(x) for x in self._flags)
        self._set_parameters()
        self._check("fmi3EnterInitializationMode", f["fmi3EnterInitializationMode"], comp,
                    False, 0.0, t0, False, 0.0)
        self._check("fmi3ExitInitializationMode", f["fmi3ExitInitializationMode"], comp)

    def step(self, t: float, h: float) -> None:
        self._t = t
        st = self._doStep3(self._comp, t, h, True, *self._flag_refs)
        if st > 1:
            raise self._fail("fmi3DoStep", st)
        event, terminate, early, last = (x.value for x in self._flags)
        if early or terminate or event:
            what = ("returned early" if early else "asked to terminate the simulation"
                    if terminate else "asked for event handling")
            self._state = "error"
            raise FmuError(
                f"FMU {self.name!r} ({self.path.name}): fmi3DoStep from t = {t:.6g} s "
                f"(h = {h:g} s) {what} at t = {last:.6g} s; the harness steps on a fixed grid "
                "without event "
                "mode and instantiated it with earlyReturnAllowed = eventModeUsed = false",
                self.name, "fmi3DoStep", t, 3)
