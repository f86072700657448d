"""Does an FMU's binary provide the functions its modelDescription declares? Checked up front.

FMI asks a binary to export the common functions of its version plus those of every interface
it declares (:func:`required`). :func:`check_binary` loads the binary in a *child process*
(``ctypes`` dlopen + dlsym; a library that crashes or hangs in its constructor cannot take
scmil down, and a watchdog ends a hang: ``--fmu-timeout``, at least :data:`LOAD_WAIT_MIN`) and,
before any scenario runs:

- refuses, with ``<fmu>: declares FMI 2.0 ModelExchange but its binary lacks fmi2..., ...``, an
  FMU whose chosen interface (the port map's ``[fmu] interface``, else co-simulation when it has
  both) lacks functions, or whose binary cannot be loaded at all (missing dependency, not a
  shared library, crash or hang while loading);
- returns a warning for an FMU with both interfaces whose other half is broken (it runs
  through the complete one); :func:`binary_warnings` gives the same later to the units, so
  ``run.json`` lists it.

When a unit loads the binary itself (:func:`loader`), the same check is made again in that
process (a cheap dlsym per function): a function the interface needs is an
:class:`~harness.fmi.archive.FmuArchiveError`, one it does not need may be absent (FMPy would
otherwise refuse an FMI 3.0 binary lacking e.g. the Model Exchange functions of an FMU used as
co-simulation).
"""

from __future__ import annotations

import inspect
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Iterable
from functools import cache
from pathlib import Path
from typing import Any

from harness.fmi.archive import ArchiveInfo, FmuArchiveError, check_archive

TAGS = {"cs": "CoSimulation", "me": "ModelExchange"}
#: the child may take this long at least to load a binary (s), whatever ``--fmu-timeout`` says
#: (that is a watchdog per FMI call: 1 ms would not even start the child's interpreter)
LOAD_WAIT_MIN = 5.0
#: FMI 3.0 functions of one interface only (fmi3FunctionTypes.h); the rest are common
_FMI3_ONLY = {
    "cs": {"fmi3InstantiateCoSimulation", "fmi3EnterStepMode", "fmi3GetOutputDerivatives",
           "fmi3DoStep"},
    "me": {"fmi3InstantiateModelExchange", "fmi3EnterContinuousTimeMode",
           "fmi3CompletedIntegratorStep", "fmi3SetTime", "fmi3SetContinuousStates",
           "fmi3GetContinuousStateDerivatives", "fmi3GetEventIndicators",
           "fmi3GetContinuousStates", "fmi3GetNominalsOfContinuousStates",
           "fmi3GetNumberOfEventIndicators", "fmi3GetNumberOfContinuousStates"},
    "se": {"fmi3InstantiateScheduledExecution", "fmi3ActivateModelPartition"},
}

# the child: load the library, look each name up, write what is missing (JSON) to a file (the
# library may print on stdout itself)
_CHILD = r"""
import ctypes, json, sys
out, lib, names = sys.argv[1], sys.argv[2], sys.argv[3:]
try:
    h = ctypes.CDLL(lib)
except OSError as e:
    res = {"error": str(e)}
else:
    res = {"missing": [n for n in names if not hasattr(h, n)]}
with open(out, "w") as f:
    json.dump(res, f)
"""


def _wrapper(version: str, interface: str) -> Any:
    if version == "2.0":
        from fmpy.fmi2 import FMU2Model, FMU2Slave

        return FMU2Slave if interface == "cs" else FMU2Model
    from fmpy.fmi3 import FMU3Model, FMU3Slave

    return FMU3Slave if interface == "cs" else FMU3Model


@cache
def bound_by_fmpy(version: str, interface: str) -> frozenset[str]:
    """The functions FMPy's wrapper class for this version and interface binds when loading."""
    cls = _wrapper(version, interface)
    prefix = "fmi2" if version == "2.0" else "fmi3"
    return frozenset(n for n, _ in inspect.getmembers(cls) if n.startswith(prefix))


@cache
def required(version: str, interface: str) -> frozenset[str]:
    """What FMI ``version`` ("2.0" / "3.0") asks of a binary declaring ``interface`` ("cs" /
    "me"): the common functions and those of that interface (FMI 2.0: FMPy's FMU2Slave /
    FMU2Model are exactly that; FMI 3.0: FMPy binds all, the interface-only ones are split)."""
    if version == "2.0":
        return bound_by_fmpy(version, interface)
    others = set().union(*(v for k, v in _FMI3_ONLY.items() if k != interface))
    return frozenset(bound_by_fmpy(version, interface) - others)


def _lacks(info: ArchiveInfo, interface: str, missing: Iterable[str]) -> str:
    names = sorted(set(missing))
    shown = ", ".join(names[:12]) + (f" and {len(names) - 12} more" if len(names) > 12 else "")
    return f"declares FMI {info.fmi_version} {TAGS[interface]} but its binary lacks {shown}"


def _binary_of(info: ArchiveInfo, interface: str) -> str:
    import fmpy

    md = info.model_description
    ident = (md.coSimulation if interface == "cs" else md.modelExchange).modelIdentifier
    folder = fmpy.platform if info.fmi_version == "2.0" else fmpy.platform_tuple
    return f"binaries/{folder}/{ident}{fmpy.sharedLibraryExtension}"


def probe(path: Path, binary: str, names: Iterable[str], timeout: float) -> list[str]:
    """The ``names`` that ``binary`` (an archive member) does not export, found by loading it
    in a child process; raise :class:`FmuArchiveError` when it cannot be loaded, crashes or
    does not finish loading within ``timeout`` s."""
    def fail(what: str) -> FmuArchiveError:
        return FmuArchiveError(what, where=str(path))

    folder = binary.rsplit("/", 1)[0] + "/"
    tmp = tempfile.mkdtemp(prefix="scmil_probe_")
    try:
        with zipfile.ZipFile(path) as z:  # its folder: dependencies may lie next to it
            for info in z.infolist():
                if info.filename.startswith(folder) and not info.is_dir():
                    z.extract(info, tmp)
        lib = Path(tmp, binary)
        out = Path(tmp, "probe.json")
        try:
            p = subprocess.run([sys.executable, "-I", "-S", "-c", _CHILD, str(out), str(lib),
                                *names], cwd=lib.parent, stdin=subprocess.DEVNULL,
                               capture_output=True, timeout=timeout,
                               env={**os.environ, "TMPDIR": tmp})
        except subprocess.TimeoutExpired:
            raise fail(f"its binary {binary} did not finish loading within {timeout:g} s "
                       "(a hang in its initialisation code? the wait is --fmu-timeout, at "
                       f"least {LOAD_WAIT_MIN:g} s)") from None
        if p.returncode < 0:
            try:
                sig = signal.Signals(-p.returncode).name
            except ValueError:
                sig = f"signal {-p.returncode}"
            raise fail(f"its binary {binary} crashed while being loaded (killed by signal "
                       f"{-p.returncode}, {sig}: in its initialisation code); scmil was not "
                       "affected: the binary was loaded in a child process")
        try:
            res = json.loads(out.read_text())
        except (OSError, ValueError):
            raise fail(f"its binary {binary} ended the process that loaded it (exit status "
                       f"{p.returncode}) in its initialisation code") from None
        if "error" in res:  # dlerror() names the private copy: name the member instead
            raise fail(f"cannot load its binary {binary}: "
                       f"{str(res['error']).replace(str(lib), binary)}")
        return list(res["missing"])
    except (OSError, zipfile.BadZipFile) as e:
        raise fail(f"cannot extract its binary {binary}: {type(e).__name__}: {e}") from e
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: (resolved path, size, mtime) -> warnings of the last check, for the units built later
_WARNINGS: dict[tuple[str, int, int], list[str]] = {}


def _key(path: Path) -> tuple[str, int, int]:
    st = path.stat()
    return str(path.resolve()), st.st_size, st.st_mtime_ns


def check_binary(path: str | Path, interface: str | None = None, timeout: float = 10.0,
                 portmap: str | None = None) -> list[str]:
    """Check the binary of the FMU at ``path`` against what it declares (module docstring);
    returns the warnings, raises :class:`FmuArchiveError` naming the FMU.

    ``interface``: ``"cs"`` / ``"me"`` as chosen by ``portmap`` (its file, named in the
    error), or ``None`` for the FMU's own choice (co-simulation when it has both)."""
    path = Path(path)
    try:
        info = check_archive(path, interface)
    except FmuArchiveError as e:
        if interface is None or portmap is None or e.where is None:
            raise
        raise FmuArchiveError(f"{e.what} (interface = {interface!r} from the port map "
                              f"{portmap})", where=e.where) from e
    md = info.model_description
    declared = [k for k in TAGS if (md.coSimulation if k == "cs" else md.modelExchange)]
    chosen = info.interface
    names = sorted(set().union(*(required(info.fmi_version, k) for k in declared)))
    by_binary: dict[str, list[str]] = {}
    for k in declared:
        b = _binary_of(info, k)
        if b not in by_binary:
            try:
                by_binary[b] = probe(path, b, names, max(timeout, LOAD_WAIT_MIN))
            except FmuArchiveError:
                if b == info.binary:
                    raise
                by_binary[b] = names  # the other interface's own binary is unusable
    lacking = {k: sorted(required(info.fmi_version, k) & set(by_binary[_binary_of(info, k)]))
               for k in declared}
    warnings = []
    if lacking[chosen]:
        what = _lacks(info, chosen, lacking[chosen])
        other = next((k for k in declared if k != chosen and not lacking[k]), None)
        if interface is not None and portmap is not None:
            what += f" (interface = {chosen!r} from the port map {portmap})"
        elif other is not None:
            what += (f"; its {TAGS[other]} interface is complete: interface = \"{other}\" in "
                     "the port map's [fmu] table uses that one")
        raise FmuArchiveError(what, where=str(path))
    for k in declared:
        if k != chosen and lacking[k]:
            warnings.append(f"{path.name}: {_lacks(info, k, lacking[k])}; the harness runs it "
                            f"through its complete {TAGS[chosen]} interface")
    _WARNINGS[_key(path)] = warnings
    return warnings


def binary_warnings(path: str | Path) -> list[str]:
    """The warnings of the last :func:`check_binary` of this file in this process (none if it
    was not checked, or has changed since)."""
    try:
        return list(_WARNINGS.get(_key(Path(path)), ()))
    except OSError:
        return []


class MissingFunctions(Exception):
    """Raised by a :func:`loader` class for a binary lacking functions its interface needs."""

    def __init__(self, names: list[str]) -> None:
        super().__init__(", ".join(names))
        self.names = names


@cache
def loader(version: str, interface: str) -> Any:
    """FMPy's wrapper class for ``version`` / ``interface``, loading only what the binary has:
    a function the interface requires and the binary lacks raises :class:`MissingFunctions`
    (the library is freed); one it does not require is left out of ``_functions``."""
    base = _wrapper(version, interface)
    need = required(version, interface)
    every = bound_by_fmpy(version, interface)

    class Loader(base):  # type: ignore[misc, valid-type]
        def __dir__(self) -> list[str]:  # FMPy binds every fmi* member dir() lists
            absent = getattr(self, "_scmil_absent", frozenset())
            return [n for n in super().__dir__() if n not in absent]

        def _loadFunctions(self) -> None:
            absent = frozenset(n for n in every if not hasattr(self.dll, n))
            if absent & need:
                import fmpy

                fmpy.freeLibrary(self.dll._handle)
                raise MissingFunctions(sorted(absent & need))
            self._scmil_absent = absent
            super()._loadFunctions()

    Loader.__name__ = Loader.__qualname__ = base.__name__  # FMPy reads the prefix from it
    return Loader


def lacks_message(info: ArchiveInfo, names: list[str]) -> str:
    """The refusal of a unit whose binary lacks ``names`` (see :func:`check_binary`)."""
    return _lacks(info, info.interface, names)
