"""``scmil validate [--out DIR]``: the toolchain validation report.

The checks live in :mod:`harness.validation`; this module is the command line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.validation.suite import DEFAULT_OUT, DETERMINISM_SCENARIO, run_checks, write_validation


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil validate", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT,
                    help=f"output folder (default: {DEFAULT_OUT})")
    ap.add_argument("--scenario", type=Path, default=DETERMINISM_SCENARIO,
                    help="scenario run twice for the determinism check")
    ap.add_argument("--duration", type=float, default=None,
                    help="cut the determinism scenario to this many seconds (faster)")
    args = ap.parse_args(argv)
    if not args.scenario.is_file():
        print(f"scmil: error: {args.scenario}: scenario not found", file=sys.stderr)
        return 2
    sections = run_checks(args.scenario, args.duration)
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
