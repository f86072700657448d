"""``scmil wheel [--bus CONFIG] [--driver scenario|hands-off|PROFILE.csv] [--inject SPEC]``:
the steering-wheel emulator as a CAN node of its own (Steering FMU + driver, in real time).

It answers the loop's command frames (``scmil run SCENARIO --hil``) on the bus of ``--bus``
(default ``harness/can/hil.toml``: python-can-remote on 127.0.0.1:54701) until Ctrl-C /
SIGTERM or ``--duration``. A real wheel or steering ECU replaces it by configuration alone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from harness.hil.injection import __doc__ as inject_doc

    ap = argparse.ArgumentParser(prog="scmil wheel", description=__doc__.split("\n")[0],
                                 epilog=inject_doc, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--bus", type=Path, default=None, metavar="CONFIG",
                    help="CAN configuration TOML (default harness/can/hil.toml)")
    ap.add_argument("--scenario", default=None, metavar="SCENARIO",
                    help="scenario whose Steering parameters (and driver) the wheel uses")
    ap.add_argument("--driver", default="hands-off", metavar="scenario|hands-off|CSV",
                    help="driver at the wheel: the scenario's driver model, none, or a torque "
                         "profile CSV (time,T_driver)")
    ap.add_argument("--inject", action="append", default=[], metavar="SPEC",
                    help="fault to inject, e.g. crc@5s, counter-jump@3s, delay=20ms@4s, "
                         "drop=10%% (repeatable; list below)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="stop after this many seconds of wall time (default: until Ctrl-C)")
    ap.add_argument("--damping", type=float, default=None, metavar="B",
                    help="LoHA damping the wheel closes at 1 kHz, N.m.s/rad at LoHA = 1 "
                         "(default: the controller's B_loha for --scenario; the loop then runs "
                         "its controller with B_loha = 0)")
    ap.add_argument("--rt-priority", type=int, default=None, metavar="N",
                    help="SCHED_FIFO priority 1..99 (default: [hil] rt_priority of --bus; 0 off)")
    args = ap.parse_args(argv)

    from harness.hil.injection import parse_fault
    from harness.hil.loop import load_hil_config
    from harness.hil.wheel_node import profile_driver, scenario_driver, serve, steering_unit
    from harness.scenario.loader import load_scenario

    faults = [parse_fault(s) for s in args.inject]  # UserError -> scmil: error: ...
    cfg = load_hil_config(args.bus)
    if args.driver not in ("hands-off", "scenario") and not Path(args.driver).is_file():
        ap.error(f"--driver {args.driver!r}: not 'scenario', 'hands-off' or an existing CSV")
    if args.driver == "scenario" and args.scenario is None:
        ap.error("--driver scenario needs --scenario")
    sc = load_scenario(args.scenario) if args.scenario is not None else None
    if args.driver == "scenario":
        driver = scenario_driver(sc)
    elif args.driver == "hands-off":
        driver = None
    else:
        driver = profile_driver(args.driver)
    steering, damping = steering_unit(sc)
    if args.damping is not None:
        damping = args.damping
    bus = cfg.bridge.bus

    def ready() -> None:
        print(f"scmil wheel: ready on {bus.interface} {bus.channel} (driver {args.driver}, "
              f"LoHA damping {damping:g} N.m.s/rad"
              f"{', faults ' + ', '.join(args.inject) if args.inject else ''})", flush=True)

    prio = cfg.rt_priority if args.rt_priority is None else args.rt_priority
    stats = serve(bus, steering, driver or (lambda t, w: 0.0), faults, args.duration, ready,
                  rt_priority=prio, damping=damping)
    print(f"scmil wheel: {stats.cycles} cycles, {stats.commands} commands "
          f"({stats.command_errors} bad), {stats.sent} frames sent, {stats.dropped} dropped, "
          f"{stats.delayed} delayed, {stats.error_frames} error frames, "
          f"{stats.bus_errors} bus errors", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
