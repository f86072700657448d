"""``scmil validate [--out DIR]``: the toolchain validation report.

The checks live in :mod:`harness.validation`; this module is the command line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.cosim.system import ConfigError
from harness.inputs import number
from harness.outputs import prepare_out_dir
from harness.scenario.loader import load_scenario
from harness.validation.suite import DEFAULT_OUT, DETERMINISM_SCENARIO, run_checks, write_validation


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil validate", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"output folder (default: {DEFAULT_OUT})")
    ap.add_argument("--scenario", type=Path, default=DETERMINISM_SCENARIO,
                    help="scenario run twice for the determinism check")
    ap.add_argument("--duration", type=float, default=None,
                    help="cut the determinism scenario to this many seconds (faster)")
    ap.add_argument("--results", type=Path, default=None,
                    help="a results folder of `scmil run`: check its verdicts (independent "
                         "monitor, judged again from the recorded series)")
    args = ap.parse_args(argv)
    # inputs and the output folder checked before the (long) checks run
    load_scenario(args.scenario)
    if args.results is not None:
        from reports.results import scenario_folders

        scenario_folders(args.results)  # missing / empty / being written: scmil: error
    if args.duration is not None:
        number(args.duration, "--duration", ConfigError, lo=0.0, lo_open=True, hi=3600.0,
               unit="s")
    prepare_out_dir(args.out)
    sections = run_checks(args.scenario, args.duration, results=args.results)
    paths = write_validation(sections, args.out)
    for s in sections:
        c = s.counts
        bad = [r.id for r in s.rows if r.status != "pass"]
        print(f"{s.title}: {s.status.upper()} ({c['pass']} passed, {c['fail']} failed, "
              f"{c['n/a']} n/a)" + (f": {', '.join(bad)}" if bad else ""))
    print(f"report: {paths['html']}")
    print(f"junit:  {paths['junit']}")
    print(f"json:   {paths['summary']}")
    return 0 if all(s.status == "pass" for s in sections) else 1


if __name__ == "__main__":
    sys.exit(main())
