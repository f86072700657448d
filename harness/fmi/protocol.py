"""The compact pipe protocol between an :class:`~harness.fmi.isolated.IsolatedUnit` and its worker.

Every message is a frame ``<u32 length><payload>``; the payload's first byte is the operation.
Per communication step there is exactly ONE request and ONE response per unit: the proxy keeps
``set_inputs`` / ``update`` / ``step`` calls in a batch and sends them with the next
``get_outputs`` (a :data:`BATCH`), whose response carries the outputs as packed doubles. Values
are little-endian IEEE doubles, so nothing is rounded on the way (results are bit-identical to
the in-process unit). Other requests (setup, initialize, safe state, terminate) are rare and
carry pickles.

Batch entries: ``i`` + n_in doubles (set inputs), ``u`` + t (update), ``s`` + t, h (step),
``g`` (get outputs; always last). Responses: ``o`` + n_out doubles, ``k`` + pickle (ok),
``e`` + pickle of the failure as data (:func:`harness.fmi.worker._error`: type, message, user
error family with where / what, FMI call or request, simulated time, status; the traceback in
a field of its own, printed only with ``SCMIL_DEBUG`` / ``scmil --debug``).

Before each entry the worker writes its operation and time into a small shared breadcrumb
(:class:`Breadcrumb`, an mmap of a file in the private temp folder), so after a crash or a hang
the proxy can say which call it was in and at which simulated time.
"""

from __future__ import annotations

import mmap
import os
import struct
from pathlib import Path

SETUP, INIT, BATCH, SAFE, TERMINATE = b"C", b"I", b"B", b"F", b"T"
OK, OUTPUTS, ERROR = b"k", b"o", b"e"
SET, UPDATE, STEP, GET = b"i", b"u", b"s", b"g"
LEN = struct.Struct("<I")
TIME = struct.Struct("<d")
STEP_ARGS = struct.Struct("<dd")
CRUMB = struct.Struct("<cd")

#: the call each operation stands for (FMI 2.0 names; the unit in the worker makes the calls)
CALLS = {SETUP: "loading the FMU (archive check, port map)",
         INIT: "initialization (fmi2Instantiate ... fmi2ExitInitializationMode)",
         SET: "set_inputs (fmi2SetReal/Integer)", UPDATE: "update",
         STEP: "step (fmi2DoStep)", GET: "get_outputs (fmi2GetReal/Integer)",
         SAFE: "safe_state (fmi2SetReal of safe values)",
         TERMINATE: "terminate (fmi2Terminate, fmi2FreeInstance)", b"\0": "startup"}


def spin_seconds() -> float:
    """How long the proxy polls for a reply before sleeping until it comes
    (``SCMIL_ISOLATE_SPIN_US``, default 0: always sleep, the polite choice on a shared machine;
    a dedicated machine with a free core may gain from e.g. 50)."""
    try:
        return max(0.0, float(os.environ.get("SCMIL_ISOLATE_SPIN_US", "0"))) * 1e-6
    except ValueError:
        return 0.0


def frame(payload: bytes) -> bytes:
    return LEN.pack(len(payload)) + payload


def read_exact(fd: int, n: int) -> bytes:
    """``n`` bytes from ``fd``; fewer only at end of file."""
    chunks = []
    while n:
        b = os.read(fd, n)
        if not b:
            break
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def read_frame(fd: int, data: bytes = b"") -> bytes:
    """The payload of the frame that ``data`` (already read, maybe all of it) starts; the rest
    is read from ``fd``. ``b""`` at end of file."""
    if len(data) < 4:
        data += read_exact(fd, 4 - len(data))
        if len(data) < 4:
            return b""
    n = LEN.unpack_from(data)[0]
    body = data[4:]
    if len(body) < n:
        body += read_exact(fd, n - len(body))
    return body


class Breadcrumb:
    """Where the worker is: (operation, simulated time), in a 9-byte shared mapping."""

    def __init__(self, path: Path, create: bool = False) -> None:
        if create:
            path.write_bytes(bytes(CRUMB.size))
        self._f = open(path, "r+b")  # noqa: SIM115 - kept open with the mapping
        self._m = mmap.mmap(self._f.fileno(), CRUMB.size)

    def write(self, op: bytes, t: float) -> None:
        CRUMB.pack_into(self._m, 0, op, t)

    def read(self) -> tuple[bytes, float]:
        return CRUMB.unpack_from(self._m, 0)

    def close(self) -> None:
        self._m.close()
        self._f.close()
