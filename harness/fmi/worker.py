"""Worker process of an out-of-process FMU: ``python -m harness.fmi.worker READ_FD WRITE_FD CRUMB``.

It builds the FMU unit in-process here (:func:`harness.fmi.isolated.in_process_unit`, the same
code as without isolation) and serves the proxy's requests (:mod:`harness.fmi.protocol`) until
``terminate`` or the end of its input pipe (the parent went away). SIGINT is ignored: Ctrl-C is
the parent's to handle (it then asks for the safe state and terminate). If the FMU's code
crashes, this process dies and the proxy reports the signal; its temp files live in the
parent's private folder (``TMPDIR``), which the parent removes. Every failure of a request
goes back as data (:func:`_error`: type, message, FMI call or request, simulated time; the
traceback separately), so nothing this process prints contains a traceback unless
``SCMIL_DEBUG`` is set (``scmil --debug``).
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import sys
import traceback
from pathlib import Path

from harness.fmi import protocol as P

#: user-error families that cross the pipe as themselves (the parent raises the same kind)
USER_FAMILIES = ("FmuArchiveError", "PortMapError", "ConfigError", "UserError")


def _error(e: BaseException, op: bytes, t: float) -> bytes:
    """The failure as data (never as text with a traceback in it): its type, message, the
    FMI call (or the request) and simulated time; the traceback travels separately, for
    ``scmil --debug``."""
    from harness.errors import UserError

    user = isinstance(e, UserError)
    fmi = not user and all(hasattr(e, a) for a in ("unit", "call", "time", "status"))
    family = next((c.__name__ for c in type(e).__mro__ if c.__name__ in USER_FAMILIES),
                  "UserError") if user else None
    fields = {"type": type(e).__name__, "message": str(e), "user": user, "family": family,
              "what": getattr(e, "what", None), "where": getattr(e, "where", None),
              "fmi": fmi, "call": e.call if fmi else P.CALLS.get(op, repr(op)),
              "time": e.time if fmi else (None if op in (P.SETUP, b"\0") else t),
              "status": e.status if fmi else 3,
              "traceback": traceback.format_exc()}
    return P.ERROR + pickle.dumps(fields)


def serve(rfd: int, wfd: int, crumb: P.Breadcrumb) -> int:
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
        op = op_now = msg[:1]
        try:
            if unit is None and op in (P.BATCH, P.INIT):
                raise RuntimeError("the FMU unit was not set up (its setup request failed)")
            if op == P.BATCH:
                pos, end = 1, len(msg)
                while pos < end:
                    sub = op_now = msg[pos:pos + 1]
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
                if unit is not None:  # None: its setup failed, nothing runs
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
            reply = _error(e, op_now, unit_t)
        os.write(wfd, P.frame(reply))


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        rfd, wfd = int(argv[0]), int(argv[1])
        crumb = P.Breadcrumb(Path(argv[2]))
        return serve(rfd, wfd, crumb)
    except BrokenPipeError:  # the parent went away
        return 0
    except Exception as e:  # outside any request (a broken pipe protocol): one line, no
        # traceback (SCMIL_DEBUG=1: the traceback too); the proxy reports the exit status
        if os.environ.get("SCMIL_DEBUG"):
            traceback.print_exc()
        print(f"scmil: worker process: {type(e).__name__}: {e}", file=sys.stderr)
        return 70


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
