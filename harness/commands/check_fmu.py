"""``scmil check-fmu FMU [--portmap MAP] [--html FILE]``: does a vehicle FMU fit the harness?

Prints one line per finding (OK / WARN / FAIL / SKIP, with the port-map change that fixes a
FAIL) and writes the same as HTML (default ``check-fmu-<name>.html``). Exit 0 when nothing
fails, 1 when a check fails, 2 for an unusable archive or bad arguments. The checks are in
:mod:`harness.fmi.check`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.fmi.check import check_fmu, write_html


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil check-fmu", description=__doc__.split("\n")[0])
    ap.add_argument("fmu", type=Path)
    ap.add_argument("--portmap", type=Path, help="the port map to check (default: identity)")
    ap.add_argument("--html", type=Path, help="HTML report (default check-fmu-<name>.html)")
    args = ap.parse_args(argv)
    findings = check_fmu(args.fmu, args.portmap)  # UserError -> scmil: error: ..., exit 2
    for f in findings:
        print(f"{f.level.upper():<5} {f.topic}: {f.text}")
        if f.fix and f.level != "ok":
            print(f"      fix: {f.fix}")
    out = args.html or Path(f"check-fmu-{args.fmu.stem}.html")
    write_html(findings, args.fmu, out)
    failed = any(f.level == "fail" for f in findings)
    print(f"{'FAIL' if failed else 'PASS'}: {args.fmu} ({out})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
