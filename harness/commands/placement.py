"""The FMU-placement options of every command that runs FMUs (``run``, ``simulate``, ``sweep``):
``--isolate`` / ``--no-isolate`` (default: out of process exactly for FMUs not built by this
project) and ``--fmu-timeout`` (the per-call watchdog of out-of-process FMUs, 1 ms ... 1 day)."""

from __future__ import annotations

import argparse

from harness.cosim.system import ConfigError
from harness.fmi.isolated import DEFAULT_TIMEOUT, INIT_TIMEOUT
from harness.inputs import number

ISOLATE_HELP = ("run every FMU in its own worker process (default: only FMUs not built by this "
                "project)")
NO_ISOLATE_HELP = "run every FMU in this process (fastest; a crash ends scmil)"
#: range of ``--fmu-timeout`` (s): below 1 ms no FMU call can answer (the round trip to the
#: worker process alone takes tens of µs); beyond a day it is no watchdog (and the wait's
#: arithmetic overflows long before 1e300)
FMU_TIMEOUT_RANGE = (1e-3, 86_400.0)


def add_placement_arguments(ap: argparse.ArgumentParser, isolate_help: str = ISOLATE_HELP,
                            no_isolate_help: str = NO_ISOLATE_HELP) -> None:
    iso = ap.add_mutually_exclusive_group()
    iso.add_argument("--isolate", dest="isolate", action="store_true", default=None,
                     help=isolate_help)
    iso.add_argument("--no-isolate", dest="isolate", action="store_false", help=no_isolate_help)
    ap.add_argument("--fmu-timeout", type=float, default=DEFAULT_TIMEOUT, metavar="S",
                    help="watchdog per call of an out-of-process FMU, "
                         f"{FMU_TIMEOUT_RANGE[0]:g} ... {FMU_TIMEOUT_RANGE[1]:g} s (default "
                         f"{DEFAULT_TIMEOUT:g} s; initialization: at least {INIT_TIMEOUT:g} s)")


def check_fmu_timeout(args: argparse.Namespace) -> float:
    """``--fmu-timeout``, checked: a finite number of seconds in :data:`FMU_TIMEOUT_RANGE`."""
    lo, hi = FMU_TIMEOUT_RANGE
    args.fmu_timeout = number(args.fmu_timeout, "--fmu-timeout", ConfigError, lo=lo, hi=hi,
                              unit="s")
    return args.fmu_timeout
