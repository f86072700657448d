"""Worker process of an out-of-process FMU: ``python -m harness.fmi.worker READ_FD WRITE_FD CRUMB``.

It builds the FMU unit in-process here (:func:`harness.fmi.isolated.in_process_unit`, the same
code as without isolation) and serves the proxy's requests (:mod:`harness.fmi.protocol`) until
``terminate`` or the end of its input pipe (the parent went away). SIGINT is ignored: Ctrl-C is
the parent's to handle (it then asks for the safe state and terminate). If the FMU's code
crashes, this process dies and the proxy reports the signal; its temp files live in the
parent's private folder (``TMPDIR``), which the parent removes.
"""

from __future__ import annotations

import pickle
import signal
import struct
import sys
import traceback
from pathlib import Path

from harness.fmi import protocol as P


def _error(e: BaseException) -> bytes:
    fields = {"type": type(e).__name__, "message": str(e), "call": getattr(e, "call", None),
              "time": getattr(e, "time", None), "status": getattr(e, "status", 3)}
    if not hasattr(e, "call"):
        fields["traceback"] = traceback.format_exc(limit=8)
    return P.ERROR + pickle.dumps(fields)


def serve(rfd: int, wfd: int, crumb: P.Breadcrumb) -> int:
    import os

    from harness.fmi.isolated import in_process_unit

    unit = None
    out_fmt = in_fmt = None
    unit_t = 0.0  # the unit's last time, for the breadcrumb
    # blocks: no spinning here (measured: three polling processes on two busy cores are many
    # times slower than sleeping until the request comes)
    while True:
        msg = P.read_frame(rfd, os.read(rfd, 65536))  # one read per request, as a rule
        if not msg:
            return 0  # parent closed the pipe
        op = msg[:1]
        try:
            if op == P.BATCH:
                pos, end = 1, len(msg)
                while pos < end:
                    sub = msg[pos:pos + 1]
                    pos += 1
                    if sub == P.SET:
                        vals = in_fmt.unpack_from(msg, pos)
                        pos += in_fmt.size
                        crumb.write(sub, unit_t)
                        unit.set_inputs(vals)
                    elif sub == P.STEP:
                        t, h = P.STEP_ARGS.unpack_from(msg, pos)
                        pos += 16
                        unit_t = t
                        crumb.write(sub, t)
                        unit.step(t, h)
                    elif sub == P.UPDATE:
                        (unit_t,) = P.TIME.unpack_from(msg, pos)
                        pos += 8
                        crumb.write(sub, unit_t)
                        unit.update(unit_t)
                    else:  # GET, last
                        crumb.write(sub, unit_t)
                        reply = P.OUTPUTS + out_fmt.pack(*unit.get_outputs())
                        break
                else:
                    reply = P.OK
            elif op == P.SETUP:
                crumb.write(op, 0.0)
                kwargs = pickle.loads(msg[1:])
                unit = in_process_unit(**kwargs)
                in_fmt = struct.Struct(f"<{len(unit.inputs)}d")
                out_fmt = struct.Struct(f"<{len(unit.outputs)}d")
                from harness.cosim.unit import Unit  # does update() do anything? (the
                reply = P.OK + pickle.dumps(type(unit).update is not Unit.update)  # proxy skips)
            elif op == P.INIT:
                (unit_t,) = P.TIME.unpack_from(msg, 1)
                crumb.write(op, unit_t)
                unit.initialize(unit_t)
                reply = P.OK + pickle.dumps(None)
            elif op == P.SAFE:
                crumb.write(op, unit_t)
                unit.safe_state()
                reply = P.OK + pickle.dumps(None)
            elif op == P.TERMINATE:
                crumb.write(op, unit_t)
                if unit is not None:
                    unit.terminate()
                os.write(wfd, P.frame(P.OK + pickle.dumps(None)))
                return 0
            else:
                raise RuntimeError(f"worker: unknown request {op!r}")
        except Exception as e:  # reported to the proxy, which raises it in the parent
            reply = _error(e)
        os.write(wfd, P.frame(reply))


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    rfd, wfd = int(argv[0]), int(argv[1])
    crumb = P.Breadcrumb(Path(argv[2]))
    return serve(rfd, wfd, crumb)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
