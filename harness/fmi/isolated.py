"""Out-of-process FMUs: an FMU unit run in its own worker process behind a proxy unit.

:class:`IsolatedUnit` is a :class:`~harness.cosim.unit.Unit` like any other (the master does not
care): its ports, feedthrough and warnings come from the same unit built in this process without
loading the binary, and the worker (:mod:`harness.fmi.worker`) builds that unit again and makes
the FMI calls. The exchange (:mod:`harness.fmi.protocol`) is one request/response per step
(inputs, update and step batched with the next ``get_outputs``), values as packed doubles: the
results are bit-identical to the in-process unit. ``scmil bench cosim --isolated`` measures the
added cost per step.

Failures become :class:`~harness.fmi.fmu_unit.FmuError` naming the FMU, the call, the simulated
time and, for a crash, the signal (the master turns it into a ``SimulationError``; the run's
results so far are kept):

- a crash (e.g. SIGSEGV in ``fmi2DoStep``): the pipe closes; the exit signal is reported;
- a hang: every request has a watchdog, :data:`DEFAULT_TIMEOUT` s (initialization:
  :data:`INIT_TIMEOUT` s at least); on expiry the worker is killed (SIGKILL) and the error
  names the call it was in.

Every temp file of the worker (the extracted FMU, the breadcrumb) is inside one private
``tempfile.mkdtemp`` folder of this process (the worker's ``TMPDIR``), removed at
``terminate()`` and on every failure, so a crash leaves nothing behind.

:func:`open_unit` decides in or out of process; :func:`in_process_unit` is the one place that
builds an in-process FMU unit (the FMI 2/3 CS/ME factory drops in there).
"""

from __future__ import annotations

import logging
import os
import pickle
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time as _time
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path

from harness.cosim.system import ConfigError
from harness.cosim.unit import Unit
from harness.errors import UserError
from harness.fmi import protocol as P
from harness.fmi.factory import open_fmu
from harness.fmi.fmu_unit import FmuArchiveError, FmuError
from harness.fmi.portmap import PortMap, PortMapError

log = logging.getLogger(__name__)

#: default per-call watchdog (s); ``scmil run --fmu-timeout``
DEFAULT_TIMEOUT = 10.0
#: initialization (extract, load, instantiate, initialize) may take at least this long (s)
INIT_TIMEOUT = 60.0
#: wait this long (s) for a reply by polling before sleeping until it comes
SPIN = P.spin_seconds()


def in_process_unit(path: str | Path, name: str | None = None,
                    portmap: PortMap | str | Path | None = None,
                    parameters: Mapping[str, float] | None = None,
                    step_size: float | None = None, logging_on: bool = False) -> Unit:
    """The FMU as an in-process unit (FMI 2.0 / 3.0, co-simulation or Model Exchange: the
    factory picks)."""
    return open_fmu(path, name=name, portmap=portmap, parameters=parameters,
                    step_size=step_size, logging_on=logging_on)


def open_unit(path: str | Path, name: str | None = None,
              portmap: PortMap | str | Path | None = None,
              parameters: Mapping[str, float] | None = None, step_size: float | None = None,
              logging_on: bool = False, isolate: bool = False,
              timeout: float = DEFAULT_TIMEOUT) -> Unit:
    """The FMU as a unit, in this process or (``isolate``) in its own worker process."""
    kw = dict(path=path, name=name, portmap=portmap, parameters=parameters,
              step_size=step_size, logging_on=logging_on)
    return IsolatedUnit(timeout=timeout, **kw) if isolate else in_process_unit(**kw)


class _SameCpu:
    """While out-of-process units live, this thread and their workers share one CPU.

    The exchange is a strict ping-pong (only one side works at a time), and on a busy machine a
    wake-up on another CPU waits for that CPU; on the same CPU the woken side runs as the other
    blocks (measured: ``scmil bench cosim --isolated``). ``SCMIL_ISOLATE_PIN=0`` turns it off.
    The thread's own CPU set is restored when the last worker ends."""

    def __init__(self) -> None:
        self.users = 0
        self.saved: set[int] | None = None
        self.cpu: int | None = None

    @staticmethod
    def _current_cpu() -> int | None:
        try:  # field 39 of /proc/thread-self/stat: the CPU this thread last ran on
            text = Path("/proc/thread-self/stat").read_text()
            return int(text.rsplit(")", 1)[1].split()[36])
        except (OSError, ValueError, IndexError):
            return None

    def acquire(self, pid: int) -> None:
        if os.environ.get("SCMIL_ISOLATE_PIN", "1") == "0" or not hasattr(os, "sched_setaffinity"):
            return
        try:
            if self.users == 0:
                self.saved = os.sched_getaffinity(0)
                cpu = self._current_cpu()
                self.cpu = cpu if cpu in self.saved else min(self.saved)
                os.sched_setaffinity(0, {self.cpu})
            self.users += 1
            os.sched_setaffinity(pid, {self.cpu})
        except OSError:  # e.g. not permitted in a container: just slower
            pass

    def release(self) -> None:
        if self.users == 0:
            return
        self.users -= 1
        if self.users == 0 and self.saved:
            try:
                os.sched_setaffinity(0, self.saved)
            except OSError:
                pass


_SAME_CPU = _SameCpu()

#: user errors the worker reports by family (harness.fmi.worker.USER_FAMILIES)
_USER_ERRORS: dict[str, type[UserError]] = {
    "FmuArchiveError": FmuArchiveError, "PortMapError": PortMapError,
    "ConfigError": ConfigError, "UserError": UserError}


def _one_line(text: str) -> str:
    return " ".join(str(text).split()) if "\n" in str(text) else str(text)


def _cleanup(proc: subprocess.Popen | None, fds: Sequence[int], directory: str) -> None:
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass
    shutil.rmtree(directory, ignore_errors=True)


class IsolatedUnit(Unit):
    """An FMU unit whose FMI calls run in a worker process (see the module docstring)."""

    def __init__(self, path: str | Path, name: str | None = None,
                 portmap: PortMap | str | Path | None = None,
                 parameters: Mapping[str, float] | None = None, step_size: float | None = None,
                 logging_on: bool = False, timeout: float = DEFAULT_TIMEOUT) -> None:
        local = in_process_unit(path, name, portmap, parameters, step_size, logging_on)
        self.meta = local  # never initialized here: its binary is not loaded in this process
        self.name, self.path = local.name, Path(path)
        self.inputs, self.outputs, self.step_size = local.inputs, local.outputs, step_size
        self.feedthrough = local.feedthrough
        self.feedthrough_inputs = local.feedthrough_inputs
        self.output_dependencies = local.output_dependencies
        self.guid = getattr(local, "guid", None)
        self.warnings = list(getattr(local, "warnings", []))
        self.model_description = getattr(local, "model_description", None)
        self.portmap = getattr(local, "portmap", None)
        self.timeout = float(timeout)
        self._setup = dict(path=str(path), name=self.name, portmap=self.portmap,
                           parameters=dict(parameters or {}), step_size=step_size,
                           logging_on=logging_on)
        self._in = struct.Struct(f"<{len(self.inputs)}d")
        self._out = struct.Struct(f"<{len(self.outputs)}d")
        self._batch: list[bytes] = []
        self._inflight = False  # a request was sent whose reply is not read yet
        self._last_in: tuple[float, ...] | None = None  # inputs the worker has
        self._cached: tuple[float, ...] | None = None  # outputs, valid while nothing changed
        self._has_update = True
        self._proc: subprocess.Popen | None = None
        self._t: float | None = None
        self._dead: str | None = None  # why the worker is gone (after a failure)
        self.pid: int | None = None

    def kernel_refusal(self) -> str:
        return "runs in its own worker process; --no-isolate runs it in this one"

    # -- worker ---------------------------------------------------------------------------
    def _start(self) -> None:
        self._dir = tempfile.mkdtemp(prefix=f"scmil_iso_{self.name}_")
        crumb_path = Path(self._dir) / "breadcrumb"
        self._crumb = P.Breadcrumb(crumb_path, create=True)
        c_read, p_write = os.pipe()
        p_read, c_write = os.pipe()
        env = {**os.environ, "TMPDIR": self._dir}
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "harness.fmi.worker", str(c_read), str(c_write),
                 str(crumb_path)],
                pass_fds=(c_read, c_write), env=env, stdin=subprocess.DEVNULL,
                stdout=sys.stderr.fileno() if hasattr(sys.stderr, "fileno") else None)
        except (OSError, ValueError):
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "harness.fmi.worker", str(c_read), str(c_write),
                 str(crumb_path)], pass_fds=(c_read, c_write), env=env,
                stdin=subprocess.DEVNULL)
        finally:
            os.close(c_read)
            os.close(c_write)
        self.pid = self._proc.pid
        _SAME_CPU.acquire(self.pid)
        self._pinned = True
        self._r, self._w = p_read, p_write
        self._poll = select.poll()
        self._poll.register(p_read, select.POLLIN | select.POLLHUP | select.POLLERR)
        self._finalizer = weakref.finalize(self, _cleanup, self._proc, (p_read, p_write),
                                           self._dir)

    def _fail(self, what: str, call: str, t: float | None) -> FmuError:
        at = f" at t = {t:.6g} s" if t is not None else ""
        self._dead = what
        self._stop()
        return FmuError(f"FMU {self.name!r} ({self.path.name}, worker process): {what} during "
                        f"{call}{at}", self.name, call, t, 4)

    def _where(self) -> tuple[str, float | None]:
        try:
            op, t = self._crumb.read()
        except (ValueError, OSError):
            return "an unknown call", self._t
        return P.CALLS.get(op, repr(op)), (t if op not in (P.SETUP, b"\0") else None)

    def _request(self, payload: bytes, timeout: float) -> bytes:
        self._send(payload)
        return self._recv(timeout)

    def _send(self, payload: bytes) -> None:
        if self._inflight:  # a prefetched reply must be read before the next one
            self._recv(self.timeout)
        if self._dead is not None:
            raise FmuError(f"FMU {self.name!r} ({self.path.name}): the worker process is gone "
                           f"({self._dead})", self.name, "request", self._t, 4)
        try:
            os.write(self._w, P.frame(payload))
        except BrokenPipeError:
            pass  # it died: the read below reports how
        self._inflight = True

    def _recv(self, timeout: float) -> bytes:
        self._inflight = False
        poll = self._poll.poll
        if SPIN:  # a reply may come within microseconds: spare the sleep + wake-up
            t_spin = _time.perf_counter() + SPIN
            while not poll(0) and _time.perf_counter() < t_spin:
                pass
        deadline = _time.monotonic() + timeout
        while True:
            left = deadline - _time.monotonic()
            if left <= 0 or not poll(max(0, int(left * 1000) + 1)):
                if _time.monotonic() < deadline:
                    continue
                call, t = self._where()
                raise self._fail(f"no answer within {timeout:g} s (watchdog; the worker was "
                                 "killed)", call, t)
            break
        body = P.read_frame(self._r, os.read(self._r, 65536))
        if not body:
            call, t = self._where()
            rc = self._proc.wait(timeout=5) if self._proc is not None else None
            if rc is not None and rc < 0:
                try:
                    sig = signal.Signals(-rc).name
                except ValueError:
                    sig = f"signal {-rc}"
                what = f"the worker process was killed by signal {-rc} ({sig})"
            else:
                what = f"the worker process exited with status {rc}"
            raise self._fail(what, call, t)
        if body[:1] == P.ERROR:
            raise self._worker_error(pickle.loads(body[1:]))
        return body

    def _worker_error(self, e: dict) -> Exception:
        """The worker's failure (data, see :func:`harness.fmi.worker._error`) as the exception
        the in-process unit would have raised; a Python error of the worker itself becomes an
        FmuError naming the call and time, its traceback only in ``detail`` (and on stderr
        when ``SCMIL_DEBUG`` is set: ``scmil --debug``)."""
        if e.get("user"):
            cls = _USER_ERRORS.get(e.get("family"), UserError)
            what = e.get("what") if e.get("what") is not None else e.get("message", "")
            return cls(what, where=e.get("where"))
        if e.get("fmi"):
            return FmuError(_one_line(e["message"]), self.name, e["call"], e["time"],
                            e["status"])
        t = e.get("time")
        at = f" at t = {t:.6g} s" if t is not None else ""
        tb = e.get("traceback")
        if os.environ.get("SCMIL_DEBUG") and tb:
            print(f"scmil: debug: traceback in the worker process of FMU {self.name!r}:\n{tb}",
                  file=sys.stderr)
        return FmuError(f"FMU {self.name!r} ({self.path.name}, worker process): {e['type']}: "
                        f"{_one_line(e['message'])} during {e['call']}{at} (an error of the "
                        "harness's worker process, not an FMI status; scmil --debug prints its "
                        "traceback)", self.name, e["call"], t, 3, detail=tb)

    def _stop(self) -> None:
        if getattr(self, "_pinned", False):
            self._pinned = False
            _SAME_CPU.release()
        fin = getattr(self, "_finalizer", None)
        if fin is not None:
            try:
                self._crumb.close()
            except (ValueError, OSError):
                pass
            fin()

    # -- unit interface ---------------------------------------------------------------------
    def initialize(self, t0: float) -> None:
        self._t = t0
        self._start()
        try:
            body = self._request(P.SETUP + pickle.dumps(self._setup),
                                 max(INIT_TIMEOUT, self.timeout))
        except Exception:  # no unit in the worker: nothing to bring to a safe state
            if self._dead is None:
                self._dead = "its FMU unit could not be set up"
                self._stop()
            raise
        self._has_update = bool(pickle.loads(body[1:]))
        self._request(P.INIT + P.TIME.pack(t0), max(INIT_TIMEOUT, self.timeout))
        self._last_in = self._cached = None

    # Per step: step() sends [inputs, step, get] at once (the worker steps while the master
    # goes on with the other units); the next get_outputs() takes that reply, or, when inputs
    # changed since, sends [inputs, get]. Unchanged inputs are not re-sent, an update() of a
    # unit whose update does nothing is not sent, and outputs are re-read only after a change:
    # the FMU sees the same calls with the same values (results bit-identical), fewer trips.
    def set_inputs(self, values: Sequence[float]) -> None:
        values = tuple(values)
        if values != self._last_in:
            self._batch.append(P.SET + self._in.pack(*values))
            self._last_in = values
            self._cached = None

    def update(self, t: float) -> None:
        self._t = t
        if self._has_update:
            self._batch.append(P.UPDATE + P.TIME.pack(t))
            self._cached = None

    def step(self, t: float, h: float) -> None:
        self._t = t
        batch, self._batch = self._batch, []
        batch += (P.STEP + P.STEP_ARGS.pack(t, h), P.GET)
        self._send(P.BATCH + b"".join(batch))
        self._cached = None

    def get_outputs(self) -> Sequence[float]:
        if self._inflight and not self._batch:
            self._cached = self._out.unpack_from(self._recv(self.timeout), 1)
        elif self._cached is None or self._batch:
            batch, self._batch = self._batch, []
            batch.append(P.GET)
            self._cached = self._out.unpack_from(
                self._request(P.BATCH + b"".join(batch), self.timeout), 1)
        return self._cached

    def _flush(self) -> None:
        """Send pending inputs / steps that no get_outputs followed (before safe state etc.)."""
        if self._batch and self._dead is None:
            batch, self._batch = self._batch, []
            self._request(P.BATCH + b"".join(batch), self.timeout)

    def safe_state(self) -> None:
        """Ask the worker for the safe state. The run already failed: what goes wrong here is
        one warning line (logger ``harness.fmi.isolated``), never an exception."""
        self._batch = []  # the run failed: do not replay what followed the failure
        last: Exception | None = None
        for _ in range(2):  # the first reply read may be the prefetched step's error
            if self._dead is not None or self._proc is None:
                break
            try:
                self._request(P.SAFE, self.timeout)
                return
            except (FmuError, UserError) as e:
                last = e
        if last is not None:
            log.warning("%s: safe state not commanded: %s", self.name, last)

    def terminate(self) -> None:
        try:
            if self._dead is None and self._proc is not None:
                try:
                    self._flush()
                    self._request(P.TERMINATE, self.timeout)
                    self._proc.wait(timeout=self.timeout)
                except (FmuError, UserError, subprocess.TimeoutExpired) as e:  # one line
                    log.warning("%s: terminate in the worker process failed: %s", self.name, e)
        finally:
            self._dead = self._dead or "terminated"
            self._stop()
