"""Environment: Python, the packages against the project's minimum versions, the C compiler."""

from __future__ import annotations

import platform
import re
import sys
from importlib import metadata

from harness.validation.common import na_row, timed
from reports.html import Row, Section


def check_environment() -> Section:
    rows: list[Row] = []
    trace: list[tuple[str, str]] = [("platform", platform.platform()),
                                    ("machine", platform.machine()),
                                    ("python", sys.version.split()[0])]
    ok_py = sys.version_info >= (3, 11)
    rows.append(timed(Row(id="ENV-PYTHON", text="Python ≥ 3.11",
                          measured=sys.version.split()[0], limit="≥ 3.11",
                          status="pass" if ok_py else "fail")))
    try:
        requires = metadata.requires("scmil") or []
    except metadata.PackageNotFoundError:
        requires = []
    if not requires:
        rows.append(na_row("ENV-PACKAGES", "project packages installed", "scmil is not installed "
                        "(pip install -e .)"))
    for req in requires:
        if "extra ==" in req:
            continue
        m = re.match(r"^([A-Za-z0-9_.\-]+)\s*(?:>=\s*([0-9.]+))?", req)
        if not m:
            continue
        name, minimum = m.group(1), m.group(2)
        rid = f"ENV-PKG-{name}"
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            rows.append(timed(Row(id=rid, text=f"{name} installed", measured="missing",
                                  limit=f"≥ {minimum}" if minimum else "installed",
                                  status="fail", reason=f"{name} is not installed")))
            continue
        trace.append((name, have))
        ok = minimum is None or _version_tuple(have) >= _version_tuple(minimum)
        rows.append(timed(Row(id=rid, text=f"{name} installed, at least the required version",
                              measured=have, limit=f"≥ {minimum}" if minimum else "any",
                              status="pass" if ok else "fail",
                              reason="" if ok else f"{name} {have} is older than {minimum}")))
    from fmus.build import compiler_version

    cc = compiler_version()
    rows.append(timed(Row(id="ENV-CC", text="C compiler available (builds the FMUs)",
                          measured=cc or "none", limit="found",
                          status="pass" if cc else "fail",
                          reason="" if cc else "no cc/gcc/clang on PATH and $CC unset")))
    if cc:
        trace.append(("C compiler", cc))
    try:
        import fmpy

        trace.append(("FMPy platform", fmpy.platform))
    except ImportError:
        pass
    return Section(anchor="environment", title="Environment", rows=rows,
                   trace=[("Environment", trace)],
                   description="Interpreter, packages (minimum versions from the project's "
                               "metadata) and the C compiler.")


def _version_tuple(v: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", v)[:3])
