"""``scmil check-fmu FMU [--portmap MAP] [--html FILE]``: does a vehicle FMU fit the harness?

Prints one line per finding (OK / WARN / FAIL / SKIP, with the port-map change that fixes a
FAIL, once it has been checked to make every check pass) and writes the same as HTML (default
``check-fmu-<name>.html``). The FMU, the map and the HTML file's place are checked before any
work. Exit 0 when nothing fails, 1 when a check fails, 2 for an unusable archive or bad
arguments. The checks are in :mod:`harness.fmi.check`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harness.fmi.check import check_fmu, write_html
from harness.outputs import OutputError, prepare_out_dir


def html_target(path: Path) -> Path:
    """``path`` once an HTML file can be written there: not a folder, no file on the way,
    its folder created and writable (else an OutputError naming ``--html PATH``)."""
    where = f"--html {path}"
    if path.is_dir():
        raise OutputError("is a folder; give the report's file name (e.g. "
                          f"{path / 'check-fmu.html'})", where=where)
    for p in path.parents:
        if p.exists():
            if not p.is_dir():
                raise OutputError(f"{p} is a file, not a folder", where=where)
            break
    try:
        prepare_out_dir(path.parent if str(path.parent) else Path("."), option="--html")
    except OutputError as e:
        raise OutputError(e.what, where=where) from None
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil check-fmu", description=__doc__.split("\n")[0])
    ap.add_argument("fmu", type=Path)
    ap.add_argument("--portmap", type=Path, help="the port map to check (default: identity)")
    ap.add_argument("--html", type=Path, help="HTML report (default check-fmu-<name>.html)")
    args = ap.parse_args(argv)
    out = html_target(args.html or Path(f"check-fmu-{args.fmu.stem}.html"))
    findings = check_fmu(args.fmu, args.portmap)  # UserError -> scmil: error: ..., exit 2
    last = {f.fix: i for i, f in enumerate(findings)}  # a fix shared by checks: printed once
    for i, f in enumerate(findings):
        print(f"{f.level.upper():<5} {f.topic}: {f.text}")
        if f.fix and f.level != "ok" and last[f.fix] == i:
            print(f"      fix: {f.fix}")
    write_html(findings, args.fmu, out)
    failed = any(f.level == "fail" for f in findings)
    print(f"{'FAIL' if failed else 'PASS'}: {args.fmu} ({out})")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
