"""The FMU-placement options of every command that runs FMUs (``run``, ``simulate``, ``sweep``):
``--isolate`` / ``--no-isolate`` (default: out of process exactly for FMUs not built by this
project) and ``--fmu-timeout`` (the per-call watchdog of out-of-process FMUs)."""

from __future__ import annotations

import argparse
import math

from harness.cosim.system import ConfigError
from harness.fmi.isolated import DEFAULT_TIMEOUT, INIT_TIMEOUT

ISOLATE_HELP = ("run every FMU in its own worker process (default: only FMUs not built by this "
                "project)")
NO_ISOLATE_HELP = "run every FMU in this process (fastest; a crash ends scmil)"


def add_placement_arguments(ap: argparse.ArgumentParser, isolate_help: str = ISOLATE_HELP,
                            no_isolate_help: str = NO_ISOLATE_HELP) -> None:
    iso = ap.add_mutually_exclusive_group()
    iso.add_argument("--isolate", dest="isolate", action="store_true", default=None,
                     help=isolate_help)
    iso.add_argument("--no-isolate", dest="isolate", action="store_false", help=no_isolate_help)
    ap.add_argument("--fmu-timeout", type=float, default=DEFAULT_TIMEOUT, metavar="S",
                    help="watchdog per call of an out-of-process FMU (default "
                         f"{DEFAULT_TIMEOUT:g} s; initialization: at least {INIT_TIMEOUT:g} s)")


def check_fmu_timeout(args: argparse.Namespace) -> float:
    """``--fmu-timeout``, checked (a positive, finite number of seconds)."""
    if not (args.fmu_timeout > 0 and math.isfinite(args.fmu_timeout)):
        raise ConfigError(f"{args.fmu_timeout}: must be a positive number of seconds",
                          where="--fmu-timeout")
    return float(args.fmu_timeout)
