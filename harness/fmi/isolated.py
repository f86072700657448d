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

from harness.cosim.unit import Unit
from harness.fmi import protocol as P
from harness.fmi.factory import open_fmu
from harness.fmi.fmu_unit import FmuArchiveError, FmuError
from harness.fmi.portmap import PortMap, PortMapError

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
            e = pickle.loads(body[1:])
            if e.get("call") is None and "traceback" in e:
                if e["type"] in ("FmuArchiveError", "PortMapError", "ConfigError"):
                    raise (PortMapError if e["type"] == "PortMapError" else
                           FmuArchiveError)(e["message"])
                raise FmuError(f"FMU {self.name!r} ({self.path.name}, worker process): "
                               f"{e['type']}: {e['message']}\n{e['traceback']}", self.name,
                               "worker", self._t, 3)
            raise FmuError(e["message"], self.name, e["call"], e["time"], e["status"])
        return body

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
        body = self._request(P.SETUP + pickle.dumps(self._setup), max(INIT_TIMEOUT,
                                                                         self.timeout))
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
        self._batch = []  # the run failed: do not replay what followed the failure
        if self._dead is None and self._proc is not None:
            try:
                self._request(P.SAFE, self.timeout)
            except FmuError as e:  # e.g. the prefetched step's error: the run already failed
                if self._dead is None:
                    self._request(P.SAFE, self.timeout)
                else:
                    raise e

    def terminate(self) -> None:
        try:
            if self._dead is None and self._proc is not None:
                self._flush()
                self._request(P.TERMINATE, self.timeout)
                self._proc.wait(timeout=self.timeout)
        finally:
            self._dead = self._dead or "terminated"
            self._stop()
