"""CAN traces of a run: every frame the loop sent or received, in BLF and ASC.

Written with python-can's own writers (``can.BLFWriter``, ``can.ASCWriter``), so Vector tools,
Wireshark-class tools and ``can.LogReader`` open them. Frames are written in the order the loop
saw them, stamped with the wall clock (``time.time()``) when sent / when they arrived;
``is_rx`` tells the direction. Replay relies on that order: wheel frames between two command
frames were read by the loop step that sent the second one (:mod:`harness.can.hil_bridge`).
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import can

TRACE_NAMES = ("can.blf", "can.asc")


class TraceWriter:
    """``can.blf`` + ``can.asc`` in ``folder``; :meth:`add` one frame, :meth:`close` at the end."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.paths = [self.folder / n for n in TRACE_NAMES]
        self.writers: list[can.Listener] = [can.BLFWriter(self.paths[0]),
                                            can.ASCWriter(self.paths[1])]
        self.count = 0

    def add(self, msg: can.Message, is_rx: bool, stamp: float | None = None) -> None:
        m = copy.copy(msg)
        m.timestamp = time.time() if stamp is None else stamp
        m.is_rx = is_rx
        m.channel = 0
        for w in self.writers:
            w.on_message_received(m)
        self.count += 1

    def close(self) -> None:
        for w in self.writers:
            w.stop()
        self.writers = []


def read_trace(path: str | Path) -> list[can.Message]:
    """Every frame of a BLF / ASC trace (python-can's reader), in file order."""
    return list(can.LogReader(str(path)))
