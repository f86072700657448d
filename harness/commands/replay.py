"""``scmil replay TRACE.blf --scenario SCENARIO [--out DIR]``: drive the HiL loop with the
wheel frames of a recorded CAN trace and compare its command frames with the recorded ones.

Exit 0 when every command signal stays in its regression tube, 1 when one leaves it (or
recorded command frames cannot be compared), 2 for a bad or incomplete trace, scenario,
tolerance file, bus configuration or ``--out``, all checked before the replay runs. See
:mod:`harness.hil.replay`.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil replay", description=__doc__.split("\n")[0])
    ap.add_argument("trace", type=Path, help="can.blf (or can.asc) written by a HiL run")
    ap.add_argument("--scenario", required=True, help="the scenario the trace was recorded in")
    ap.add_argument("--out", type=Path, default=None,
                    help="write the replay's results (and its own trace) here")
    ap.add_argument("--tolerances", type=Path, default=None,
                    help="tube widths (default tests/baselines/tolerances.toml)")
    ap.add_argument("--bus", type=Path, default=None, metavar="CONFIG",
                    help="the HiL configuration the trace was recorded with (supervision, "
                         "[hil] max_round_trip; default harness/can/hil.toml)")
    args = ap.parse_args(argv)

    from harness.can.trace import MAX_TRACE_BYTES, TraceError
    from harness.hil.loop import load_hil_config
    from harness.hil.replay import ReplayError, replay
    from harness.inputs import check_file
    from harness.outputs import OutputError, prepare_out_dir
    from harness.scenario.loader import load_scenario

    if not args.trace.exists():
        raise ReplayError("no such trace file", str(args.trace))
    check_file(args.trace, "CAN trace", TraceError, MAX_TRACE_BYTES)  # a folder, a FIFO ...
    sc = load_scenario(args.scenario)
    config = load_hil_config(args.bus)
    if args.out is not None:  # created and tested before the replay runs
        out = prepare_out_dir(args.out)
        if (out / sc.stem).exists() and not (out / sc.stem).is_dir():
            raise OutputError(f"{out / sc.stem} is a file; the replay's results go into a "
                              "folder of that name", where=f"--out {out}")
    res = replay(args.trace, sc, args.out, args.tolerances, config)
    print(f"replay of {args.trace}: {res.n_recorded} recorded command frames, "
          f"{res.n_replayed} replayed")
    for note in res.notes:
        print(f"  note: {note}")
    for v in res.verdicts:
        print(v.line())
    print("PASS" if res.passed else "FAIL")
    return 0 if res.passed else 1
