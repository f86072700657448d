"""FMU conformance: FMPy's validation (``fmpy.validation.validate_fmu``) of every FMU built."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from harness.scenario.runner import repo_relative
from harness.validation.common import check_row, error_row
from reports.html import Section


def check_fmu_validation(paths: Mapping[str, Path]) -> Section:
    from fmpy import read_model_description
    from fmpy.util import sha256_checksum
    from fmpy.validation import validate_fmu

    rows, trace = [], []
    for name, path in paths.items():
        try:
            problems = validate_fmu(str(path))
        except Exception as exc:
            rows.append(error_row(f"FMU-{name}", f"{name}.fmu passes FMPy validation", exc))
            continue
        row = check_row(f"FMU-{name}", f"{name}.fmu passes fmpy.validation.validate_fmu "
                   "(modelDescription schema, variables, structure)", float(len(problems)),
                   0.0, evidence=repo_relative(path))
        if problems:
            row.reason = "; ".join(problems[:5])
        rows.append(row)
        md = read_model_description(str(path))
        trace.append((name, [("path", repo_relative(path)), ("SHA-256", sha256_checksum(str(path))),
                             ("GUID", md.guid), ("FMI version", md.fmiVersion),
                             ("generation tool", md.generationTool or ""),
                             ("variables", str(len(md.modelVariables)))]))
    return Section(anchor="fmu-validation", title="FMU validation (FMPy)", rows=rows,
                   trace=trace, description="Every FMU the project builds, checked by FMPy's "
                                            "validator.")
