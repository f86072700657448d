"""CAN traces of a run: every frame the loop sent or received, in BLF and ASC.

Written with python-can's own writers (``can.BLFWriter``, ``can.ASCWriter``), so Vector tools,
Wireshark-class tools and ``can.LogReader`` open them. Frames are written in the order the loop
saw them, stamped with the wall clock (``time.time()``) when sent / when they arrived;
``is_rx`` tells the direction. Replay relies on that order: wheel frames between two command
frames were read by the loop step that sent the second one (:mod:`harness.can.hil_bridge`).

:func:`read_trace` refuses a trace that is not whole, since a replay of half a drive would
compare only the half it has: a BLF file shorter than its header says (cut, copied while being
written) or whose header was never finalised (its writer was killed), an ASC file without its
closing ``End TriggerBlock`` line.
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import can

from harness.errors import UserError
from harness.inputs import check_file
from harness.outputs import OutputError

TRACE_NAMES = ("can.blf", "can.asc")
#: largest trace read (a 1-hour HiL run at 100 Hz x 3 frames is ~25 MB of ASC)
MAX_TRACE_BYTES = 2 * 2**30
_BLF_HEADER_SIZE = 144  # python-can's BLFWriter header; what an unfinalised file still says


class TraceError(UserError):
    """A CAN trace that cannot be read, or is not whole (names the file and what is wrong)."""


class TraceWriter:
    """``can.blf`` + ``can.asc`` in ``folder``; :meth:`add` one frame, :meth:`close` at the end."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:  # a file in the way, no permission: callers check --out first
            raise OutputError(f"cannot create the trace folder: {e.strerror or e}",
                              where=str(self.folder)) from None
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
    """Every frame of a whole BLF / ASC trace (python-can's readers), in file order; a
    :class:`TraceError` for a file that cannot be read or is cut short (module docstring)."""
    path = check_file(path, "CAN trace", TraceError, MAX_TRACE_BYTES)
    kind = path.suffix.lower()
    if kind not in (".blf", ".asc"):
        raise TraceError(f"unknown trace format {path.suffix!r}; expected a .blf or .asc file "
                         "(written by 'scmil run --hil' or '--can-link')", where=str(path))
    try:
        if kind == ".asc":
            _check_asc_end(path)
            return list(can.ASCReader(str(path)))
        reader = can.BLFReader(str(path))
        msgs = list(reader)
    except TraceError:
        raise
    except Exception as e:  # python-can's readers raise several error types on bad files
        raise TraceError(f"cannot read the trace: {type(e).__name__}: {e}",
                         where=str(path)) from None
    size = path.stat().st_size
    unfinished = reader.object_count == 0 and reader.file_size == _BLF_HEADER_SIZE
    if unfinished and size > _BLF_HEADER_SIZE:
        raise TraceError(f"the BLF header was never finalised ({len(msgs)} frames follow it): "
                         "its writer did not close it (the run was killed?), so the trace may "
                         "be incomplete", where=str(path))
    if reader.file_size != size:
        raise TraceError(f"truncated: the BLF header says {reader.file_size} bytes "
                         f"({reader.object_count} objects), the file has {size} ({len(msgs)} "
                         "frames readable); replaying part of a drive would compare only that "
                         "part", where=str(path))
    return msgs


def _check_asc_end(path: Path) -> None:
    """An ASC trace ends with ``End TriggerBlock`` (python-can's writer and Vector's)."""
    with path.open("rb") as f:
        f.seek(max(0, path.stat().st_size - 4096))
        tail = f.read().decode("latin-1").strip().splitlines()
    if not tail or tail[-1].strip().lower() != "end triggerblock":
        last = tail[-1].strip()[:60] if tail else ""
        raise TraceError(f"truncated: no closing 'End TriggerBlock' line (the last line is "
                         f"{last!r}); replaying part of a drive would compare only that part",
                         where=str(path))
