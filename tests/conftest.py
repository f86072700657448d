"""Shared fixtures: the FMUs built once per session, and a thin FMPy loader with a capturing logger.

- ``built_fmus``: ``fmus.build.ensure_built()`` -> {name: Path} for every registered FMU
  (Vehicle, Steering and SharedController once ``controller.codegen.fmu_spec`` exists).
- ``plant_fmus``: the same for Vehicle and Steering only (plant tests do not depend on the
  controller being buildable).
- ``open_fmu``: factory ``open_fmu(path, name="inst", **start) -> Slave``; the slave is
  instantiated, initialized with the given start values and freed at test teardown.
"""

from __future__ import annotations

from ctypes import byref
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

from fmus.build import ensure_built


@pytest.fixture(scope="session")
def built_fmus() -> dict[str, Path]:
    return ensure_built()


@pytest.fixture(scope="session")
def plant_fmus() -> dict[str, Path]:
    return ensure_built(["Vehicle", "Steering"])


@dataclass
class LogRecord:
    instance: str
    status: int
    category: str
    message: str


def _dispatch(env, instance, status, category, message) -> None:  # noqa: ANN001 (ctypes)
    sink = _SINKS.get(env or 0)
    if sink is not None:
        sink.append(
            LogRecord(
                (instance or b"").decode(),
                status,
                (category or b"").decode(),
                (message or b"").decode(),
            )
        )


# FMPy's logger proxy (which formats the printf-style varargs) keeps ONE Python logger per
# process: the last one registered wins. So every capture uses the same logger function and is
# told apart by its componentEnvironment, which the FMU hands back with every message.
_SINKS: dict[int, list[LogRecord]] = {}
_LOGGER = fmi2CallbackLoggerTYPE(_dispatch)
_ALLOC = fmi2CallbackAllocateMemoryTYPE(calloc)
_FREE = fmi2CallbackFreeMemoryTYPE(free)


class CapturingCallbacks:
    """fmi2CallbackFunctions whose logger appends this instance's messages to ``records``."""

    _next_id = 1

    def __init__(self) -> None:
        self.records: list[LogRecord] = []
        self.env_id = CapturingCallbacks._next_id
        CapturingCallbacks._next_id += 1
        _SINKS[self.env_id] = self.records
        self.struct = fmi2CallbackFunctions()
        self.struct.logger = _LOGGER
        self.struct.allocateMemory = _ALLOC
        self.struct.freeMemory = _FREE
        self.struct.componentEnvironment = self.env_id
        addLoggerProxy(byref(self.struct))

    def messages(self, min_status: int = 0) -> list[str]:
        return [r.message for r in self.records if r.status >= min_status]


@dataclass
class Slave:
    """An FMU2Slave plus name -> value reference, variables and captured log."""

    fmu: FMU2Slave
    vr: dict[str, int]
    model_description: object
    callbacks: CapturingCallbacks
    time: float = 0.0
    _freed: bool = field(default=False, repr=False)

    def set(self, **values: float) -> None:
        self.fmu.setReal([self.vr[k] for k in values], list(values.values()))

    def get(self, *names: str) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def get1(self, name: str) -> float:
        return self.fmu.getReal([self.vr[name]])[0]

    def step(self, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=self.time, communicationStepSize=h)
        self.time += h

    def free(self) -> None:
        if not self._freed:
            self._freed = True
            self.fmu.freeInstance()


_EXTRACTED: dict[Path, str] = {}


def unzipped(path: Path) -> str:
    """Extract each FMU once per session (FMPy loads the binary from the extracted folder)."""
    path = Path(path)
    if path not in _EXTRACTED:
        _EXTRACTED[path] = extract(str(path))
    return _EXTRACTED[path]


def make_slave(
    path: Path, name: str = "inst", initialize: bool = True, start_time: float = 0.0,
    logging_on: bool = False, **start: float
) -> Slave:
    md = read_model_description(str(path))
    fmu = FMU2Slave(
        guid=md.guid,
        unzipDirectory=unzipped(path),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )
    cb = CapturingCallbacks()
    fmu.instantiate(callbacks=cb.struct, loggingOn=logging_on)
    slave = Slave(
        fmu, {v.name: v.valueReference for v in md.modelVariables}, md, cb, time=start_time
    )
    if initialize:
        fmu.setupExperiment(startTime=start_time)
        if start:
            slave.set(**start)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
    return slave


@pytest.fixture
def open_fmu():
    slaves: list[Slave] = []

    def factory(path: Path, name: str = "inst", initialize: bool = True, **start: float) -> Slave:
        s = make_slave(path, name, initialize, **start)
        slaves.append(s)
        return s

    yield factory
    for s in slaves:
        s.free()


@pytest.fixture(scope="session")
def foreign_fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The foreign test FMUs of tests/foreign_fmus/ (SaeCar, BareCar, FaultyCar), built once."""
    from foreign_fmus.make import build_all

    return build_all(tmp_path_factory.mktemp("foreign_fmus"))
