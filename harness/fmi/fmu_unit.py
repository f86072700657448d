"""FMI 2.0 co-simulation FMUs as harness units, driven through FMPy's low-level FMU2Slave.

:class:`FmuUnit` is also the base of the FMI 3.0 co-simulation unit
(:mod:`harness.fmi.fmu3_unit`) and of the Model Exchange unit (:mod:`harness.fmi.me_unit`):
archive check, port map binding, parameters, feedthrough, batched I/O and errors are shared;
the subclasses replace how the FMU is opened (``_open``) and stepped. Pick the right one with
:func:`harness.fmi.factory.open_fmu`.

The archive is checked *before* anything is extracted or loaded
(:func:`harness.fmi.archive.check_archive`: hostile entries, zip bombs, malformed or duplicate
modelDescription, FMI 2.0 or 3.0 with the requested interface, a binary for this platform);
problems raise :class:`FmuArchiveError` naming the file and what is wrong. What the harness
copes with is collected in :attr:`FmuUnit.warnings` (:mod:`harness.fmi.diagnostics`).

At construction the port map is bound (see :mod:`harness.fmi.portmap`) and every value reference is
resolved once. Per step the unit makes one batched ``fmi2SetReal`` / ``fmi2GetReal`` (plus
Integer ones when the map has Integer ports) on preallocated ctypes arrays, calling the FMI
functions directly to keep Python overhead small. Any call returning fmi2Error / fmi2Fatal raises
:class:`FmuError` naming the FMU, the call, the time and the FMU's last log messages. The FMU's
log messages go to the Python logger ``harness.fmu.<unit name>`` and the last ones are kept in
:attr:`FmuUnit.messages`.
"""

from __future__ import annotations

import collections
import ctypes
import difflib
import logging
import math
import shutil
import tempfile
import weakref
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import fmpy
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from harness.cosim.fast_path import KernelHandle
from harness.cosim.system import ConfigError
from harness.cosim.unit import Port, Unit
from harness.fmi.archive import (  # noqa: F401 (re-exported)
    MAX_UNPACKED,
    ArchiveInfo,
    FmuArchiveError,
    check_archive,
)
from harness.fmi.diagnostics import fmu_warnings
from harness.fmi.portmap import PortMap, bind, identity_portmap, load_portmap, start_settable

log = logging.getLogger(__name__)

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


class FmuError(RuntimeError):
    """An FMI call failed (fmi2Error / fmi2Fatal), or the worker process of an out-of-process
    FMU failed; the message is one line. ``detail``: the worker's Python traceback, if any
    (not in the message: ``scmil --debug`` prints it)."""

    def __init__(self, message: str, unit: str, call: str, time: float | None, status: int,
                 detail: str | None = None):
        super().__init__(message)
        self.unit, self.call, self.time, self.status = unit, call, time, status
        self.detail = detail


# -- logging: one callbacks struct for every instance, dispatched by instance name ------------
# FMPy's native logger proxy (which formats the variadic message) keeps ONE process-global Python
# target, so every instance shares one callback and messages are routed by instance name. Other
# code (tests, plain FMPy) may install its own target; we re-install ours at every instantiate,
# so our FMUs never log into a callback that may have been freed.
_instances: weakref.WeakValueDictionary[str, FmuUnit] = weakref.WeakValueDictionary()
_callbacks: fmi2CallbackFunctions | None = None
_logger_fn: Any = None


def _log_message(env: Any, instance: bytes, status: int, category: bytes, message: bytes) -> None:
    name = instance.decode("utf-8", "replace") if instance else "?"
    text = message.decode("utf-8", "replace") if message else ""
    label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
    unit = _instances.get(name)
    if unit is not None:
        unit.messages.append(f"[{label}] {text}")
        logger = unit.logger
    else:
        logger = logging.getLogger(f"harness.fmu.{name}")
    level = logging.INFO if status == 0 else logging.WARNING if status <= 2 else logging.ERROR
    logger.log(level, "%s: [%s] %s", name, label, text)


def _shared_callbacks() -> fmi2CallbackFunctions:
    """Our callbacks struct, with our logger (re)installed as the proxy's global target."""
    global _callbacks, _logger_fn
    from fmpy.logging import addLoggerProxy

    if _callbacks is None:
        _logger_fn = fmi2CallbackLoggerTYPE(_log_message)
        cb = fmi2CallbackFunctions()
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy.free)
        _callbacks = cb
    _callbacks.logger = _logger_fn  # undo the proxy substitution so that the proxy re-targets
    addLoggerProxy(ctypes.byref(_callbacks))
    return _callbacks


def _cleanup(directory: str) -> None:
    shutil.rmtree(directory, ignore_errors=True)


#: FMPy's variable type names (FMI 2.0 and 3.0) -> how the harness exchanges them
VALUE_KINDS = {"Real": "real", "Float64": "real", "Integer": "int", "Int32": "int",
               "Boolean": "bool"}


class FmuUnit(Unit):
    """An FMI 2.0 co-simulation FMU as a unit (and the base of the FMI 3.0 / Model Exchange
    units: see the module docstring).

    Parameters
    ----------
    path:
        the ``.fmu`` file.
    name:
        unit name; default: the FMU's model name.
    portmap:
        a :class:`~harness.fmi.portmap.PortMap`, a port map file, or ``None`` for the identity map
        (every FMU input/output under its own name).
    parameters:
        values set before initialization, by FMU variable name or port map alias.
    step_size:
        communication step (s); ``None`` = the system's base step.
    logging_on:
        ask the FMU for debug logging (errors are logged either way).
    """

    #: what this class drives (check_archive's interface; accepted FMI versions)
    INTERFACE = "cs"
    FMI_VERSIONS: tuple[str, ...] = ("2.0",)
    #: prefix of the FMI function names in messages, ctypes type of Boolean values
    _PREFIX = "fmi2"
    _BOOL: Any = ctypes.c_int
    _INT_NAME = "Integer"
    _REAL_NAME = "Real"

    def __init__(
        self,
        path: str | Path,
        name: str | None = None,
        portmap: PortMap | str | Path | None = None,
        parameters: Mapping[str, float] | None = None,
        step_size: float | None = None,
        logging_on: bool = False,
    ) -> None:
        info = check_archive(path, self.INTERFACE)
        if info.fmi_version not in self.FMI_VERSIONS:
            kind = {"cs": "co-simulation", "me": "Model Exchange"}[info.interface]
            raise FmuArchiveError(
                f"{info.path}: an FMI {info.fmi_version} {kind} FMU, which {type(self).__name__} "
                "does not drive (harness.fmi.open_fmu picks the unit for an FMU)"
            )
        self.archive = info
        self.fmi_version = info.fmi_version
        self.path = info.path
        md = self.model_description = info.model_description
        self.name = name or md.modelName
        self.guid = md.guid
        self.step_size = step_size
        self.logging_on = logging_on
        if portmap is None:
            pm = identity_portmap(md)
        else:
            pm = portmap if isinstance(portmap, PortMap) else load_portmap(portmap)
        self.portmap = pm = bind(pm, md, self.path)
        #: what the harness copes with (harness.fmi.diagnostics), for run.json and check-fmu
        self.warnings: list[str] = fmu_warnings(info, pm)
        variables = {v.name: v for v in md.modelVariables}
        self._vars = variables
        self.inputs, self.outputs = (
            tuple(
                Port(b.name, b.unit, self._start(variables[b.variable], b), b.description)
                for b in bindings
            )
            for bindings in (pm.inputs, pm.outputs)
        )
        self.parameters = self._resolve_parameters(parameters or {})
        self._feedthrough(md, pm)
        self._prepare_io(pm, variables)
        self.messages: collections.deque[str] = collections.deque(maxlen=20)
        self.logger = logging.getLogger(f"harness.fmu.{self.name}")
        self._fmu: Any = None
        self._dir: str | None = None
        self._state = "created"  # created -> instantiated -> initialized -> terminated / error
        self._t: float | None = None

    # -- construction helpers -----------------------------------------------------------------
    @staticmethod
    def _start(v: Any, b: Any) -> float:
        """Canonical start value (``scale * fmu + offset``; inputs use the same relation)."""
        try:
            s = float(v.start) if v.start is not None else 0.0
        except (TypeError, ValueError):
            s = 0.0
        return b.scale * s + b.offset if math.isfinite(s) else 0.0

    def _resolve_parameters(self, params: Mapping[str, float]) -> list[tuple[Any, float]]:
        out = []
        problems = []
        for key, value in params.items():
            var_name = self.portmap.parameters.get(key, key)
            v = self._vars.get(var_name)
            if v is None:
                cands = [
                    x.name
                    for x in self.model_description.modelVariables
                    if x.causality == "parameter"
                ]
                close = difflib.get_close_matches(
                    var_name, cands + list(self.portmap.parameters), n=3, cutoff=0.6
                )
                hint = f" (did you mean {', '.join(map(repr, close))}?)" if close else ""
                problems.append(f"unknown parameter {key!r}{hint}")
                continue
            if not start_settable(v):  # parameters, or start values (initial exact/approx)
                problems.append(
                    f"{key!r} is a variable of causality {v.causality!r}, not a parameter"
                )
                continue
            try:
                fv = float(value)
            except (TypeError, ValueError):
                problems.append(f"parameter {key!r}: {value!r} is not a number")
                continue
            if not math.isfinite(fv):
                problems.append(f"parameter {key!r}: {value!r} is not finite")
            elif VALUE_KINDS.get(v.type) in ("int", "bool") and fv != int(fv):
                problems.append(f"parameter {key!r} is {v.type}, got non-integral {value!r}")
            elif v.type not in VALUE_KINDS:
                problems.append(f"parameter {key!r} is of type {v.type}, not settable here")
            else:
                out.append((v, fv))
        if problems:
            raise ConfigError(f"FMU {self.path.name} (unit {self.name!r}): " + "; ".join(problems))
        return out

    def _feedthrough(self, md: Any, pm: PortMap) -> None:
        """From ModelStructure: which mapped inputs each mapped output depends on directly."""
        by_var = {b.variable: b.name for b in pm.inputs}
        all_inputs = [v for v in md.modelVariables if v.causality == "input"]
        listed = {u.variable.name: u for u in md.outputs}
        deps_of: dict[str, frozenset[str]] = {}
        for b in pm.outputs:
            u = listed.get(b.variable)
            # no ModelStructure entry / no dependencies attribute: may depend on every input.
            # Every listed kind (dependent, fixed, tunable, discrete) acts at the same instant.
            deps = all_inputs if u is None or u.dependencies is None else u.dependencies
            deps_of[b.name] = frozenset(by_var[d.name] for d in deps if d.name in by_var)
        self.output_dependencies = deps_of
        self.feedthrough_inputs = frozenset().union(*deps_of.values())
        self.feedthrough = bool(self.feedthrough_inputs)

    def _prepare_io(self, pm: PortMap, variables: dict[str, Any]) -> None:
        def split(bindings, kind):
            return [i for i, b in enumerate(bindings)
                    if VALUE_KINDS.get(variables[b.variable].type) == kind]

        c_uint, c_double, c_int = ctypes.c_uint, ctypes.c_double, ctypes.c_int
        self._in_real, self._out_real = split(pm.inputs, "real"), split(pm.outputs, "real")
        self._in_int, self._out_int = split(pm.inputs, "int"), split(pm.outputs, "int")
        self._in_bool, self._out_bool = split(pm.inputs, "bool"), split(pm.outputs, "bool")
        vr = [variables[b.variable].valueReference for b in pm.inputs]
        self._n_in_r, self._n_in_i = len(self._in_real), len(self._in_int)
        self._n_in_b = len(self._in_bool)
        self._in_vr_r = (c_uint * self._n_in_r)(*[vr[i] for i in self._in_real])
        self._in_val_r = (c_double * self._n_in_r)()
        self._in_vr_i = (c_uint * self._n_in_i)(*[vr[i] for i in self._in_int])
        self._in_val_i = (c_int * self._n_in_i)()
        self._in_vr_b = (c_uint * self._n_in_b)(*[vr[i] for i in self._in_bool])
        self._in_val_b = (self._BOOL * self._n_in_b)()
        vr = [variables[b.variable].valueReference for b in pm.outputs]
        self._n_out_r, self._n_out_i = len(self._out_real), len(self._out_int)
        self._n_out_b = len(self._out_bool)
        self._out_vr_r = (c_uint * self._n_out_r)(*[vr[i] for i in self._out_real])
        self._out_val_r = (c_double * self._n_out_r)()
        self._out_vr_i = (c_uint * self._n_out_i)(*[vr[i] for i in self._out_int])
        self._out_val_i = (c_int * self._n_out_i)()
        self._out_vr_b = (c_uint * self._n_out_b)(*[vr[i] for i in self._out_bool])
        self._out_val_b = (self._BOOL * self._n_out_b)()
        self._in_plain = self._n_in_i == self._n_in_b == 0 and all(b.identity for b in pm.inputs)
        self._out_plain = (self._n_out_i == self._n_out_b == 0
                           and all(b.identity for b in pm.outputs))
        self._in_scale = [(b.scale, b.offset) for b in pm.inputs]
        self._out_scale = [(b.scale, b.offset) for b in pm.outputs]

    # -- errors -------------------------------------------------------------------------------
    def _fail(self, call: str, status: int) -> FmuError:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else f"illegal status {status}"
        if status >= 3:
            self._state = "error" if status == 3 else "fatal"
        at = f" at t = {self._t:.6g} s" if self._t is not None else ""
        logs = "; ".join(self.messages) or "(no messages)"
        return FmuError(
            f"FMU {self.name!r} ({self.path.name}): {call} returned {self._PREFIX}{label}{at}; "
            f"FMU log: {logs}",
            self.name,
            call,
            self._t,
            status,
        )

    def _check(self, call: str, fn: Any, *args: Any) -> None:
        st = fn(*args)
        if st > 1:
            raise self._fail(call, st)

    # -- life cycle ---------------------------------------------------------------------------
    #: keep the instance (and its extracted binary) at :meth:`terminate`: the next
    #: :meth:`initialize` resets it with ``fmi2Reset`` instead of extracting and instantiating
    #: again (sweeps run many scenarios on one set of units); :meth:`release` frees it. Only
    #: for FMI 2.0 co-simulation units (:attr:`supports_reuse`); others ignore it.
    keep_instance: bool = False

    @property
    def supports_reuse(self) -> bool:
        return type(self)._open is FmuUnit._open

    def reconfigure(self, parameters: Mapping[str, float] | None = None,
                    step_size: float | None = None) -> None:
        """New parameters (checked as at construction) and step for the next run of a unit
        whose instance is kept; takes effect at the next :meth:`initialize`."""
        self.parameters = self._resolve_parameters(parameters or {})
        self.step_size = step_size

    def release(self) -> None:
        """Free a kept instance (as :meth:`terminate` does for a unit that is not kept)."""
        self.keep_instance = False
        self.terminate()

    def initialize(self, t0: float) -> None:
        self._t = t0
        if self._fmu is not None and self._state == "kept":
            self.messages.clear()
            if self._fmu._functions["fmi2Reset"](self._comp) <= 1:
                self._state = "instantiated"
                self._setup2(t0)
                self._state = "initialized"
                return
            self.logger.warning("%s: fmi2Reset failed; instantiating again", self.name)
            keep, self.keep_instance = self.keep_instance, False
            self.terminate()  # free the instance, then the full path below
            self.keep_instance = keep
        self._extract()
        self._open(t0)
        self._state = "initialized"

    def _extract(self) -> None:
        """Unpack into a private temp folder (removed at terminate) and pick an instance name."""
        self._dir = tempfile.mkdtemp(prefix=f"scmil_{self.archive.model_identifier}_")
        self._finalizer = weakref.finalize(self, _cleanup, self._dir)
        try:
            with zipfile.ZipFile(self.path) as z:  # entries were checked in check_archive
                z.extractall(self._dir)
        except (OSError, EOFError, zipfile.BadZipFile, NotImplementedError) as e:
            # e.g. the file changed since it was checked, or the disk is full
            raise FmuArchiveError(f"cannot extract the archive: {type(e).__name__}: {e}",
                                  where=str(self.path)) from e
        inst = self.name
        n = 1
        while inst in _instances:
            n += 1
            inst = f"{self.name}#{n}"
        self.instance_name = inst
        _instances[inst] = self

    def _load(self, cls: Any) -> Any:
        """FMPy's wrapper ``cls`` (FMU2Slave, FMU3Slave, FMU2Model, ...) on the binary, as
        :func:`harness.fmi.entry_points.loader` makes it: a function the interface needs and
        the binary lacks is an :class:`FmuArchiveError` naming them."""
        from harness.fmi.entry_points import MissingFunctions, lacks_message, loader

        cls = loader(self.fmi_version, self.archive.interface)
        try:
            fmu = cls(
                guid=self.model_description.guid,
                modelIdentifier=self.archive.model_identifier,
                unzipDirectory=self._dir,
                instanceName=self.instance_name,
            )
        except MissingFunctions as e:
            raise FmuArchiveError(lacks_message(self.archive, e.names),
                                  where=str(self.path)) from None
        except Exception as e:  # name the archive member, not the private copy
            what = str(e).replace(f"{self._dir}/", "")
            raise FmuArchiveError(f"cannot load the FMU's binary: {what}",
                                  where=str(self.path)) from e
        self._fmu = fmu
        return fmu

    def _bind_fmi2(self, f: Any) -> None:
        self._setReal, self._getReal = f["fmi2SetReal"], f["fmi2GetReal"]
        self._setInteger, self._getInteger = f["fmi2SetInteger"], f["fmi2GetInteger"]
        self._setBoolean, self._getBoolean = f["fmi2SetBoolean"], f["fmi2GetBoolean"]

    def _instantiate2(self, fmu: Any, call: str) -> Any:
        """Instantiate an FMI 2.0 FMU with the shared callbacks; returns the component."""
        try:
            fmu.instantiate(callbacks=_shared_callbacks(), loggingOn=self.logging_on)
        except Exception as e:
            raise self._fail(call, 3) from e
        self._state = "instantiated"
        self._comp = fmu.component
        self._bind_fmi2(fmu._functions)
        return self._comp

    def _set_parameters(self) -> None:
        for v, value in self.parameters:
            self._set_one(v, value, "parameter")

    def _open(self, t0: float) -> None:
        """FMI 2.0 co-simulation: instantiate, parameters, initialization mode."""
        fmu = self._load(FMU2Slave)
        f = fmu._functions
        self._instantiate2(fmu, "fmi2Instantiate")
        self._doStep = f["fmi2DoStep"]
        self._setup2(t0)

    def _setup2(self, t0: float) -> None:
        """FMI 2.0 co-simulation, instantiated (or reset): experiment, parameters, init mode."""
        f, comp = self._fmu._functions, self._comp
        self._check("fmi2SetupExperiment", f["fmi2SetupExperiment"], comp, 0, 0.0, t0, 0, 0.0)
        self._set_parameters()
        self._check("fmi2EnterInitializationMode", f["fmi2EnterInitializationMode"], comp)
        self._check("fmi2ExitInitializationMode", f["fmi2ExitInitializationMode"], comp)

    def _set_one(self, v: Any, value: float, what: str) -> None:
        vr = (ctypes.c_uint * 1)(v.valueReference)
        kind = VALUE_KINDS.get(v.type)
        if kind == "real":
            fn, val = self._setReal, (ctypes.c_double * 1)(value)
        elif kind == "bool":
            fn, val = self._setBoolean, (self._BOOL * 1)(bool(value))
        else:
            fn, val = self._setInteger, (ctypes.c_int * 1)(int(value))
        self._check(f"{self._PREFIX}Set{v.type}({v.name})", fn, self._comp, vr, 1, val)

    def kernel_capable(self) -> bool:
        """The master's C fast path may make this unit's FMI calls itself when its port maps
        are plain (identity, all Real) and its master-facing methods are FmuUnit's own."""
        if not (self._in_plain and self._out_plain):
            return False
        cls = type(self)
        if any(m in vars(self) for m in ("set_inputs", "get_outputs", "step", "update")):
            return False
        return (cls.set_inputs is FmuUnit.set_inputs and cls.get_outputs is FmuUnit.get_outputs
                and cls.step is FmuUnit.step and cls.update is Unit.update)

    def kernel_refusal(self) -> str:
        """Why :meth:`kernel_capable` is False (for the master's fast-path report)."""
        pm = self.portmap
        scaled = [b.name for b in (*pm.inputs, *pm.outputs) if not b.identity]
        if scaled:
            return f"port map scales/offsets {', '.join(scaled)}"
        if self._n_in_i or self._n_out_i or self._n_in_b or self._n_out_b:
            return "Integer/Boolean ports"
        return "a subclass or wrapper overrides its FMI methods"

    def kernel_error(self, call: str, status: int) -> Exception:
        """The error this unit raises for a failed FMI call the fast path made for it."""
        return self._fail(call, status)

    def kernel_handle(self) -> KernelHandle:
        """The instance's FMI functions and arrays for the fast path (after ``initialize``)."""
        f = self._fmu._functions
        comp = self._comp.value if hasattr(self._comp, "value") else self._comp

        def addr(fn: Any) -> int:
            return ctypes.cast(fn, ctypes.c_void_p).value or 0

        return KernelHandle(comp, addr(f["fmi2SetReal"]), addr(f["fmi2GetReal"]),
                            addr(f["fmi2DoStep"]), self._in_vr_r, self._in_val_r, self._n_in_r,
                            self._out_vr_r, self._out_val_r, self._n_out_r)

    def set_inputs(self, values: Sequence[float]) -> None:
        if self._in_plain:
            self._in_val_r[:] = values
            st = self._setReal(self._comp, self._in_vr_r, self._n_in_r, self._in_val_r)
            if st > 1:
                raise self._fail(f"{self._PREFIX}Set{self._REAL_NAME}", st)
            return
        vals = [(v - o) / s for v, (s, o) in zip(values, self._in_scale, strict=True)]
        if self._n_in_r:
            self._in_val_r[:] = [vals[i] for i in self._in_real]
            self._check(
                f"{self._PREFIX}Set{self._REAL_NAME}",
                self._setReal,
                self._comp,
                self._in_vr_r,
                self._n_in_r,
                self._in_val_r,
            )
        if self._n_in_i:
            self._in_val_i[:] = [int(round(vals[i])) for i in self._in_int]
            self._check(
                f"{self._PREFIX}Set{self._INT_NAME}",
                self._setInteger,
                self._comp,
                self._in_vr_i,
                self._n_in_i,
                self._in_val_i,
            )
        if self._n_in_b:
            self._in_val_b[:] = [vals[i] != 0.0 for i in self._in_bool]
            self._check(f"{self._PREFIX}SetBoolean", self._setBoolean, self._comp,
                        self._in_vr_b, self._n_in_b, self._in_val_b)

    def get_outputs(self) -> Sequence[float]:
        st = self._getReal(self._comp, self._out_vr_r, self._n_out_r, self._out_val_r)
        if st > 1:
            raise self._fail(f"{self._PREFIX}Get{self._REAL_NAME}", st)
        if self._out_plain:
            return self._out_val_r[:]
        out = [0.0] * (self._n_out_r + self._n_out_i + self._n_out_b)
        for i, v in zip(self._out_real, self._out_val_r, strict=True):
            out[i] = v
        if self._n_out_i:
            self._check(
                f"{self._PREFIX}Get{self._INT_NAME}",
                self._getInteger,
                self._comp,
                self._out_vr_i,
                self._n_out_i,
                self._out_val_i,
            )
            for i, v in zip(self._out_int, self._out_val_i, strict=True):
                out[i] = float(v)
        if self._n_out_b:
            self._check(f"{self._PREFIX}GetBoolean", self._getBoolean, self._comp,
                        self._out_vr_b, self._n_out_b, self._out_val_b)
            for i, v in zip(self._out_bool, self._out_val_b, strict=True):
                out[i] = 1.0 if v else 0.0
        return [s * v + o for v, (s, o) in zip(out, self._out_scale, strict=True)]

    def step(self, t: float, h: float) -> None:
        self._t = t
        st = self._doStep(self._comp, t, h, 1)
        if st > 1:
            raise self._fail("fmi2DoStep", st)

    def safe_state(self) -> None:
        """Command the port map's safe values (e.g. T_assist = 0) if the FMU still accepts sets."""
        if self._state not in ("instantiated", "initialized"):
            return
        for b in self.portmap.inputs:
            if b.safe is None:
                continue
            try:
                self._set_one(self._vars[b.variable], (b.safe - b.offset) / b.scale, "safe value")
                self.logger.info("%s: safe state %s = %g", self.name, b.name, b.safe)
            except FmuError as e:
                self.logger.warning("%s: could not command safe state %s: %s", self.name, b.name, e)

    def terminate(self) -> None:
        if (self.keep_instance and self.supports_reuse and self._fmu is not None
                and self._state != "fatal"):
            if self._state == "initialized":
                st = self._fmu._functions["fmi2Terminate"](self._comp)
                if st > 1:
                    self.logger.warning(
                        "%s: fmi2Terminate returned %s", self.name, _STATUS[min(st, 5)]
                    )
            self._state = "kept"  # fmi2Reset is allowed from here (and after an error)
            return
        fmu, self._fmu = self._fmu, None
        p = self._PREFIX
        if fmu is not None:
            try:
                if self._state == "initialized":
                    st = fmu._functions[f"{p}Terminate"](fmu.component)
                    if st > 1:
                        self.logger.warning(
                            "%s: %sTerminate returned %s", self.name, p, _STATUS[min(st, 5)]
                        )
                if fmu.component is not None:
                    fmu._functions[f"{p}FreeInstance"](fmu.component)
                fmu.freeLibrary()
            finally:
                self._state = "terminated"
                _instances.pop(getattr(self, "instance_name", ""), None)
        if self._dir is not None:
            self._finalizer()
            self._dir = None
