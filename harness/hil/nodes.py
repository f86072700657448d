"""Processes of a HiL setup on one machine: bus configuration files and ``scmil wheel``
children (used by the tests and ``scmil bench hil``; the bus server is
:class:`harness.can.bus_server.BusServer`)."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from harness.can.config import BusConfig
from harness.errors import UserError


def write_bus_config(path: str | Path, bus: BusConfig, **hil: float) -> Path:
    """A ``--bus`` TOML for ``bus`` (+ ``[hil]`` values), e.g. for a server on a free port."""
    lines = ["[bus]", f'interface = "{bus.interface}"', f'channel = "{bus.channel}"']
    if hil:
        lines += ["", "[hil]", *(f"{k} = {v!r}" for k, v in hil.items())]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


class WheelProcess:
    """``python -m harness.cli wheel ARGS`` as a child; :meth:`start` waits for "ready"."""

    def __init__(self, args: list[str], log_path: str | Path | None = None) -> None:
        self.args = list(args)
        self.proc: subprocess.Popen | None = None
        self.lines: list[str] = []
        self.log_path = Path(log_path) if log_path is not None else None

    def start(self, timeout: float = 30.0) -> WheelProcess:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "harness.cli", "wheel", *self.args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1"}, text=True)
        end = time.monotonic() + timeout
        try:
            while time.monotonic() < end:
                r, _, _ = select.select([self.proc.stdout], [], [], 0.05)
                if r:
                    line = self.proc.stdout.readline()
                    if not line and self.proc.poll() is not None:
                        break
                    self.lines.append(line.rstrip("\n"))
                    if "ready on" in line:
                        return self
                elif self.proc.poll() is not None:
                    break
        except BaseException:  # Ctrl-C / SIGTERM while waiting: the child goes too
            self.kill()
            raise
        out = "\n".join(self.lines + [self.proc.stdout.read() if self.proc.stdout else ""])
        self.kill()
        raise UserError(f"the wheel process did not get ready in {timeout:g} s:\n{out}",
                        where="scmil wheel")

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def signal(self, sig: int) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def stop(self, timeout: float = 10.0) -> str:
        """SIGTERM (after SIGCONT, in case it is stopped), wait; returns its output."""
        if self.proc is None:
            return "\n".join(self.lines)
        if self.proc.poll() is None:
            self.signal(signal.SIGCONT)
            self.signal(signal.SIGTERM)
        try:
            rest, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rest, _ = self.proc.communicate()
        self.lines += (rest or "").splitlines()
        self.proc = None
        text = "\n".join(self.lines)
        if self.log_path is not None:
            self.log_path.write_text(text + "\n", encoding="utf-8")
        return text

    def kill(self) -> None:
        """SIGKILL (the wheel dies without a word)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)

    def __enter__(self) -> WheelProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
