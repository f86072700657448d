"""FMI 2.0 co-simulation FMUs as harness units, driven through FMPy's low-level FMU2Slave.

The archive is checked *before* anything is extracted or loaded (:func:`check_archive`): a zip
file, no absolute / ``..`` / symlink entries, a ``modelDescription.xml`` with ``fmiVersion`` 2.0
and a CoSimulation interface, and a binary for this platform. Problems raise
:class:`FmuArchiveError` naming the file and what is wrong.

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
import re
import shutil
import stat
import tempfile
import weakref
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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
from harness.fmi.portmap import PortMap, bind, identity_portmap, load_portmap

log = logging.getLogger(__name__)

#: refuse archives that would unpack to more than this (bytes)
MAX_UNPACKED = 1 << 30
_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]


class FmuArchiveError(ConfigError):
    """An FMU file that cannot be used; the message names the file and the problem."""


class FmuError(RuntimeError):
    """An FMI call failed (fmi2Error / fmi2Fatal)."""

    def __init__(self, message: str, unit: str, call: str, time: float | None, status: int):
        super().__init__(message)
        self.unit, self.call, self.time, self.status = unit, call, time, status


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


# -- archive checks ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ArchiveInfo:
    path: Path
    model_description: Any  # fmpy.model_description.ModelDescription
    binary: str  # archive member of this platform's shared library


def check_archive(path: str | Path) -> ArchiveInfo:
    """Check an FMU file without extracting or loading it; raise :class:`FmuArchiveError`."""
    path = Path(path)

    def fail(what: str) -> FmuArchiveError:
        return FmuArchiveError(f"{path}: {what}")

    if not path.is_file():
        raise fail("no such FMU file")
    if not zipfile.is_zipfile(path):
        raise fail("not an FMU: the file is not a zip archive")
    try:
        with zipfile.ZipFile(path) as z:
            infos = z.infolist()
            total = 0
            for info in infos:
                name = info.filename
                parts = name.replace("\\", "/").split("/")
                if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
                    raise fail(f"unsafe archive entry {name!r}: absolute path")
                if ".." in parts:
                    raise fail(f"unsafe archive entry {name!r}: '..' path component (zip-slip)")
                mode = info.external_attr >> 16
                if info.create_system == 3 and stat.S_ISLNK(mode):
                    raise fail(f"unsafe archive entry {name!r}: symbolic link")
                if info.flag_bits & 0x1:
                    raise fail(f"archive entry {name!r} is encrypted")
                total += info.file_size
            if total > MAX_UNPACKED:
                raise fail(f"archive unpacks to {total} bytes (limit {MAX_UNPACKED})")
            names = {i.filename for i in infos}
            if "modelDescription.xml" not in names:
                raise fail("modelDescription.xml is missing at the archive root")
            xml = z.read("modelDescription.xml")
    except zipfile.BadZipFile as e:
        raise fail(f"corrupt zip archive: {e}") from e
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as e:
        raise fail(f"modelDescription.xml is not well-formed XML: {e}") from e
    if root.tag != "fmiModelDescription":
        raise fail(f"modelDescription.xml root element is {root.tag!r}, not fmiModelDescription")
    version = root.get("fmiVersion")
    if version != "2.0":
        raise fail(f"fmiVersion {version!r} is not supported (this harness drives FMI 2.0 FMUs)")
    if root.find("CoSimulation") is None:
        kinds = [e.tag for e in root if e.tag in ("ModelExchange", "CoSimulation")]
        raise fail(f"no CoSimulation interface (the FMU provides {', '.join(kinds) or 'none'})")
    try:
        md = fmpy.read_model_description(str(path), validate=True)
    except Exception as e:
        raise fail(f"invalid modelDescription.xml: {e}") from e
    ident = md.coSimulation.modelIdentifier
    binary = f"binaries/{fmpy.platform}/{ident}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        platforms = sorted(
            {n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2}
        )
        raise fail(
            f"no binary for this platform: {binary} is missing "
            f"(binaries for: {', '.join(p for p in platforms if p) or 'none'})"
        )
    return ArchiveInfo(path, md, binary)


def _cleanup(directory: str) -> None:
    shutil.rmtree(directory, ignore_errors=True)


class FmuUnit(Unit):
    """An FMI 2.0 co-simulation FMU as a unit.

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

    def __init__(
        self,
        path: str | Path,
        name: str | None = None,
        portmap: PortMap | str | Path | None = None,
        parameters: Mapping[str, float] | None = None,
        step_size: float | None = None,
        logging_on: bool = False,
    ) -> None:
        info = check_archive(path)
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
        self._fmu: FMU2Slave | None = None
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
            if v.causality != "parameter":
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
            elif v.type in ("Integer", "Boolean") and fv != int(fv):
                problems.append(f"parameter {key!r} is {v.type}, got non-integral {value!r}")
            elif v.type not in ("Real", "Integer", "Boolean"):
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
        def split(bindings):
            real = [i for i, b in enumerate(bindings) if variables[b.variable].type == "Real"]
            intg = [i for i, b in enumerate(bindings) if variables[b.variable].type != "Real"]
            return real, intg

        c_uint, c_double, c_int = ctypes.c_uint, ctypes.c_double, ctypes.c_int
        self._in_real, self._in_int = split(pm.inputs)
        self._out_real, self._out_int = split(pm.outputs)
        vr = [variables[b.variable].valueReference for b in pm.inputs]
        self._n_in_r, self._n_in_i = len(self._in_real), len(self._in_int)
        self._in_vr_r = (c_uint * self._n_in_r)(*[vr[i] for i in self._in_real])
        self._in_val_r = (c_double * self._n_in_r)()
        self._in_vr_i = (c_uint * self._n_in_i)(*[vr[i] for i in self._in_int])
        self._in_val_i = (c_int * self._n_in_i)()
        vr = [variables[b.variable].valueReference for b in pm.outputs]
        self._n_out_r, self._n_out_i = len(self._out_real), len(self._out_int)
        self._out_vr_r = (c_uint * self._n_out_r)(*[vr[i] for i in self._out_real])
        self._out_val_r = (c_double * self._n_out_r)()
        self._out_vr_i = (c_uint * self._n_out_i)(*[vr[i] for i in self._out_int])
        self._out_val_i = (c_int * self._n_out_i)()
        self._in_plain = self._n_in_i == 0 and all(b.identity for b in pm.inputs)
        self._out_plain = self._n_out_i == 0 and all(b.identity for b in pm.outputs)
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
            f"FMU {self.name!r} ({self.path.name}): {call} returned fmi2{label}{at}; "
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
    def initialize(self, t0: float) -> None:
        md = self.model_description
        self._t = t0
        self._dir = tempfile.mkdtemp(prefix=f"scmil_{md.coSimulation.modelIdentifier}_")
        self._finalizer = weakref.finalize(self, _cleanup, self._dir)
        with zipfile.ZipFile(self.path) as z:  # entries were checked in check_archive
            z.extractall(self._dir)
        inst = self.name
        n = 1
        while inst in _instances:
            n += 1
            inst = f"{self.name}#{n}"
        self.instance_name = inst
        _instances[inst] = self
        try:
            fmu = FMU2Slave(
                guid=md.guid,
                modelIdentifier=md.coSimulation.modelIdentifier,
                unzipDirectory=self._dir,
                instanceName=inst,
            )
        except Exception as e:
            raise FmuArchiveError(f"{self.path}: cannot load the FMU's binary: {e}") from e
        self._fmu = fmu
        f = fmu._functions
        try:
            fmu.instantiate(callbacks=_shared_callbacks(), loggingOn=self.logging_on)
        except Exception as e:
            raise self._fail("fmi2Instantiate", 3) from e
        self._state = "instantiated"
        comp = fmu.component
        self._comp = comp
        self._setReal, self._getReal = f["fmi2SetReal"], f["fmi2GetReal"]
        self._setInteger, self._getInteger = f["fmi2SetInteger"], f["fmi2GetInteger"]
        self._doStep = f["fmi2DoStep"]
        self._check("fmi2SetupExperiment", f["fmi2SetupExperiment"], comp, 0, 0.0, t0, 0, 0.0)
        for v, value in self.parameters:
            self._set_one(v, value, "parameter")
        self._check("fmi2EnterInitializationMode", f["fmi2EnterInitializationMode"], comp)
        self._check("fmi2ExitInitializationMode", f["fmi2ExitInitializationMode"], comp)
        self._state = "initialized"

    def _set_one(self, v: Any, value: float, what: str) -> None:
        vr = (ctypes.c_uint * 1)(v.valueReference)
        if v.type == "Real":
            self._check(
                f"fmi2SetReal({v.name})",
                self._setReal,
                self._comp,
                vr,
                1,
                (ctypes.c_double * 1)(value),
            )
        else:
            fn = self._fmu._functions["fmi2SetBoolean" if v.type == "Boolean" else "fmi2SetInteger"]
            self._check(
                f"fmi2Set{v.type}({v.name})", fn, self._comp, vr, 1, (ctypes.c_int * 1)(int(value))
            )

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
                raise self._fail("fmi2SetReal", st)
            return
        vals = [(v - o) / s for v, (s, o) in zip(values, self._in_scale, strict=True)]
        if self._n_in_r:
            self._in_val_r[:] = [vals[i] for i in self._in_real]
            self._check(
                "fmi2SetReal",
                self._setReal,
                self._comp,
                self._in_vr_r,
                self._n_in_r,
                self._in_val_r,
            )
        if self._n_in_i:
            self._in_val_i[:] = [int(round(vals[i])) for i in self._in_int]
            self._check(
                "fmi2SetInteger",
                self._setInteger,
                self._comp,
                self._in_vr_i,
                self._n_in_i,
                self._in_val_i,
            )

    def get_outputs(self) -> Sequence[float]:
        st = self._getReal(self._comp, self._out_vr_r, self._n_out_r, self._out_val_r)
        if st > 1:
            raise self._fail("fmi2GetReal", st)
        if self._out_plain:
            return self._out_val_r[:]
        out = [0.0] * (self._n_out_r + self._n_out_i)
        for i, v in zip(self._out_real, self._out_val_r, strict=True):
            out[i] = v
        if self._n_out_i:
            self._check(
                "fmi2GetInteger",
                self._getInteger,
                self._comp,
                self._out_vr_i,
                self._n_out_i,
                self._out_val_i,
            )
            for i, v in zip(self._out_int, self._out_val_i, strict=True):
                out[i] = float(v)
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
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            try:
                if self._state == "initialized":
                    st = fmu._functions["fmi2Terminate"](fmu.component)
                    if st > 1:
                        self.logger.warning(
                            "%s: fmi2Terminate returned %s", self.name, _STATUS[min(st, 5)]
                        )
                if fmu.component is not None:
                    fmu._functions["fmi2FreeInstance"](fmu.component)
                fmu.freeLibrary()
            finally:
                self._state = "terminated"
                _instances.pop(getattr(self, "instance_name", ""), None)
        if self._dir is not None:
            self._finalizer()
            self._dir = None
