"""Ctrl-C and SIGTERM: stop a run at its next step, keep what it computed.

The CLI installs :func:`signal_handlers` around every command. Outside a simulation a signal
raises :class:`Signalled` at once (the CLI prints one line and exits 130 / 143, no traceback).
Inside :meth:`StopFlag.deferred` (a scenario run and the writing of its results) the first
signal only sets the flag; the master's progress hook (:meth:`StopFlag.check`, called every
``progress_every`` base steps) then raises :class:`RunInterrupted`, a
:class:`~harness.cosim.master.SimulationError`: the master attaches the rows recorded so far,
gives every unit ``safe_state()`` and ``terminate()``, and the runner writes the partial results
marked ``completed: false`` with the reason. A second signal during a run does not wait.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator

from harness.cosim.master import SimulationError

#: exit status of a command stopped by a signal: 128 + signal number (shell convention)
EXIT_STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143}


def signal_name(signum: int) -> str:
    return signal.Signals(signum).name


class Signalled(BaseException):  # noqa: N818 - like KeyboardInterrupt, not an error
    """A signal outside a run: unwind the command (not caught by ``except Exception``)."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"interrupted by {signal_name(signum)}")
        self.signum = signum


class RunInterrupted(SimulationError):
    """The run was stopped at ``time`` by a signal; the recorder holds the rows so far."""

    def __init__(self, signum: int, time: float) -> None:
        super().__init__(f"interrupted by {signal_name(signum)} at t = {time:.6g} s",
                         time=time)
        self.signum = signum


class StopFlag:
    """The process's pending-signal state (one instance: :data:`STOP`)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._deferring = 0

    def _handle(self, signum: int, frame: object) -> None:
        first = self.signum is None
        if first:
            self.signum = signum
        if self._deferring and first:
            return  # the run stops at its next check
        raise Signalled(signum)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[StopFlag]:
        """Within: a first signal is only noted (see :meth:`check`)."""
        self._deferring += 1
        try:
            yield self
        finally:
            self._deferring -= 1

    def check(self, t: float, t_end: float | None = None) -> None:
        """Progress hook of the master: raise :class:`RunInterrupted` once a signal came."""
        if self.signum is not None:
            raise RunInterrupted(self.signum, t)

    def progress(self, then: Callable[[float, float], None] | None = None
                 ) -> Callable[[float, float], None]:
        """A master progress callback that checks the flag, then calls ``then``."""
        def cb(t: float, t_end: float) -> None:
            self.check(t, t_end)
            if then is not None:
                then(t, t_end)
        return cb

    def raise_if_pending(self) -> None:
        """After a deferred block: unwind when a signal came during it."""
        if self.signum is not None:
            raise Signalled(self.signum)


STOP = StopFlag()


@contextlib.contextmanager
def signal_handlers() -> Iterator[StopFlag]:
    """Install the SIGINT / SIGTERM handlers of :data:`STOP` (main thread only; elsewhere a
    no-op) and restore the previous ones after."""
    if threading.current_thread() is not threading.main_thread():
        yield STOP
        return
    old = {s: signal.getsignal(s) for s in EXIT_STATUS}
    STOP.signum = None
    for s in EXIT_STATUS:
        signal.signal(s, STOP._handle)
    try:
        yield STOP
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        STOP.signum = None  # a later run in this process (tests, library use) starts clean
