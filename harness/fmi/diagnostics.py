"""Imperfections of an FMU (and of its port map) that the harness copes with: as warnings.

Among them: an FMU with both interfaces whose other half's binary is broken
(:func:`harness.fmi.entry_points.check_binary`, made before any scenario).

Nothing is assumed silently. Each function returns plain strings ``"<FMU file>: <what>; <what
the harness does instead>"``; the units keep them in ``unit.warnings``, ``scmil run`` prints them
and writes them to ``run.json`` (``"warnings"``), ``scmil check-fmu`` lists them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from harness.fmi.archive import ArchiveInfo
from harness.fmi.portmap import PortMap, declared_unit


def archive_warnings(info: ArchiveInfo) -> list[str]:
    """FMPy validator findings and an empty ``ModelStructure/InitialUnknowns``."""
    name = Path(info.path).name
    out = []
    if info.empty_initial_unknowns:
        out.append(f"{name}: ModelStructure/InitialUnknowns is empty although the FMU has "
                   "outputs (FMI 2.0 requires them listed); the harness does not use it: it "
                   "reads every mapped output after fmi2ExitInitializationMode")
    for p in info.problems:
        if info.empty_initial_unknowns and "InitialUnknowns" in p:
            continue  # said above, with what the harness does
        out.append(f"{name}: FMPy validation: {p}")
    return out


def dependency_warnings(md: Any, pm: PortMap, fmu_path: str | Path) -> list[str]:
    """Mapped outputs whose ModelStructure entry has no ``dependencies`` (or no entry at all)."""
    listed = {u.variable.name: u for u in md.outputs}
    missing = [b for b in pm.outputs
               if (u := listed.get(b.variable)) is None or u.dependencies is None]
    if not missing or not any(v.causality == "input" for v in md.modelVariables):
        return []
    names = ", ".join(f"{b.variable!r}" for b in missing[:8]) + (" ..." if len(missing) > 8 else "")
    return [f"{Path(fmu_path).name}: output(s) {names} have no 'dependencies' in ModelStructure: "
            "the harness assumes each depends directly on every input (direct feedthrough); a "
            "loop through them is broken by a one-step delay ('algebraic loop: delaying "
            "connection ...')"]


def unit_warnings(md: Any, pm: PortMap, fmu_path: str | Path) -> list[str]:
    """Variables that declare no unit but to which the map gives one (taken on trust)."""
    variables = {v.name: v for v in md.modelVariables}
    given_units = []
    initial = tuple(pm.initial.values.values()) if pm.initial is not None else ()
    for bindings in (pm.inputs, pm.outputs, initial):
        for b in bindings:
            v = variables.get(b.variable)
            given = b.fmu_unit if b.fmu_unit not in ("", "\0") else b.unit
            if v is not None and not declared_unit(v) and given not in ("", "\0"):
                given_units.append(f"{b.variable} = {given!r}")
    if not given_units:
        return []
    return [f"{Path(fmu_path).name}: {len(given_units)} variable(s) declare no unit; the port "
            f"map ({pm.where}) gives them one, taken on trust: {', '.join(given_units)}"]


def fmu_warnings(info: ArchiveInfo, pm: PortMap) -> list[str]:
    """Every warning of one FMU bound through ``pm``."""
    from harness.fmi.entry_points import binary_warnings

    md = info.model_description
    return [*archive_warnings(info), *binary_warnings(info.path),
            *dependency_warnings(md, pm, info.path), *unit_warnings(md, pm, info.path)]
