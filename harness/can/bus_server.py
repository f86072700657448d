"""A CAN bus that crosses processes without CAN hardware: python-can-remote's server.

``python -m can_remote -i virtual -c CHANNEL -H 127.0.0.1 -p PORT`` (package
``python-can-remote``) serves one python-can bus over a websocket; each client opens it with
``can.Bus(interface="remote", channel="ws://127.0.0.1:PORT/")`` and the server relays every
frame between its clients (each client gets its own python-can ``virtual`` bus inside the server
process, so a frame reaches every other client, not its sender). Why this one and not
python-can-hub or ``udp_multicast``: docs/architecture.md, "HiL over CAN".

:class:`BusServer` starts that server as a child process on the loopback address only, waits
until it accepts connections and stops it again (tests, ``scmil bench hil``, ``.ci/run``).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from harness.can.config import BusConfig, CanConfigError

HOST = "127.0.0.1"
#: the port documented in the README / harness/can/hil.toml (python-can-remote's default)
DEFAULT_PORT = 54701


def set_realtime(priority: int, pid: int = 0) -> str | None:
    """SCHED_FIFO at ``priority`` for process ``pid`` (0: this one); the refusal, else None.

    Opt-in (``[hil] rt_priority``, ``--rt-priority``): the HiL nodes block on the bus or sleep
    between their steps, so a real-time policy costs others little CPU but keeps the
    neighbours' load out of the step timing. The kernel's RT throttling still applies.
    """
    try:
        os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(int(priority)))
        return None
    except (OSError, AttributeError, ValueError) as e:
        return f"SCHED_FIFO {priority} refused: {e}"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def remote_bus_config(port: int = DEFAULT_PORT) -> BusConfig:
    """The client side: python-can's ``remote`` interface to a server on 127.0.0.1:``port``."""
    return BusConfig(interface="remote", channel=f"ws://{HOST}:{port}/")


class BusServer:
    """``python -m can_remote`` on 127.0.0.1 as a child process (context manager)."""

    def __init__(self, port: int | None = None, channel: str = "scmil",
                 log_path: str | Path | None = None, rt_priority: int = 0) -> None:
        self.port = free_port() if port is None else int(port)
        self.channel = channel
        self.log_path = Path(log_path) if log_path is not None else None
        self.proc: subprocess.Popen | None = None
        self.rt_priority = int(rt_priority)

    @property
    def bus_config(self) -> BusConfig:
        return remote_bus_config(self.port)

    def start(self, timeout: float = 15.0) -> BusServer:
        cmd = [sys.executable, "-m", "can_remote", "-i", "virtual", "-c", self.channel,
               "-H", HOST, "-p", str(self.port)]
        out = self.log_path.open("ab") if self.log_path is not None else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env=dict(os.environ))
        finally:
            if self.log_path is not None:
                out.close()
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise CanConfigError(f"CAN bus server {' '.join(cmd)} exited with "
                                     f"{self.proc.returncode} (is python-can-remote installed?)")
            try:
                with socket.create_connection((HOST, self.port), timeout=0.2):
                    if self.rt_priority:  # its relay threads inherit the policy
                        set_realtime(self.rt_priority, self.proc.pid)
                    return self
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise CanConfigError(f"CAN bus server on {HOST}:{self.port} did not start in {timeout} s")

    def stop(self) -> None:
        if self.proc is None:
            return
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def __enter__(self) -> BusServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
