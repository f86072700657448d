"""Tool-qualification data (``docs/qualification.toml``) and the known anomalies
(``reports/known_anomalies.toml``): document fields, scenario labels and order, the safety
context, the use cases with their TI / TD / TCL, the tool requirements with the evidence that
verifies each, the malfunction analysis, the known limitations and anomalies.

The wording lives in the TOML, next to the docs, so a reviewer edits it without touching code;
this module only reads and checks it (a missing key or a dangling reference names the file and
the key). What the evidence says is decided by :mod:`reports.qualification_case` on the results.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.inputs import read_toml

REPO = Path(__file__).resolve().parents[1]
DEFAULT_QUALIFICATION = REPO / "docs" / "qualification.toml"
DEFAULT_ANOMALIES = Path(__file__).with_name("known_anomalies.toml")

#: ISO 26262-8 Table 3: the TCL that a tool impact and a tool error detection give
TCL = {("TI1", "TD1"): "TCL1", ("TI1", "TD2"): "TCL1", ("TI1", "TD3"): "TCL1",
       ("TI2", "TD1"): "TCL1", ("TI2", "TD2"): "TCL2", ("TI2", "TD3"): "TCL3"}
#: evidence kinds a tool requirement may name (reports.qualification_case evaluates them)
EVIDENCE_KINDS = ("check", "test", "req", "regression", "config", "result")
CONFIG_EVIDENCE = ("fmu-hashes", "versions")
RESULT_EVIDENCE = ("check-fmu", "foreign-vehicle-run", "bench-hil")
_ID = re.compile(r"^[A-Z][A-Z0-9]*-[0-9]+$")


class QualificationError(UserError):
    """The qualification data file is missing or malformed."""


@dataclass(frozen=True)
class ScenarioInfo:
    stem: str
    label: str
    paper: bool = False
    compare_with: str | None = None
    compare_metrics: tuple[str, ...] = ()
    explanation: str = ""


@dataclass(frozen=True)
class UseCase:
    id: str
    name: str
    text: str
    tool_impact: str
    tool_impact_rationale: str
    tool_detection: str
    tool_detection_rationale: str
    tcl: str
    requirements: tuple[str, ...]


@dataclass(frozen=True)
class ToolRequirement:
    id: str
    text: str
    evidence: tuple[str, ...]
    abnormal_operation: bool = False
    #: test files that also verify it (shown when the --tests JUnit has them; a failure there
    #: fails the requirement, their absence does not keep it from being evidenced)
    verified_by: tuple[str, ...] = ()


@dataclass(frozen=True)
class Malfunction:
    id: str
    name: str
    effect: str
    detection: str
    requirements: tuple[str, ...]


@dataclass(frozen=True)
class Anomaly:
    id: str
    title: str
    text: str
    workaround: str
    use_cases: tuple[str, ...]
    status: str
    since: str
    requirements: tuple[str, ...] = ()
    deviation: str = ""


@dataclass
class Qualification:
    path: Path
    document: dict[str, Any]
    tool: dict[str, Any]
    scenarios: dict[str, ScenarioInfo]
    safety: dict[str, str]
    use_cases: list[UseCase]
    not_intended: list[dict[str, str]]
    tool_requirements: list[ToolRequirement]
    malfunctions: list[Malfunction]
    limitations: list[dict[str, str]]
    anomalies: list[Anomaly] = field(default_factory=list)
    anomalies_path: Path | None = None
    environment_checks: tuple[str, ...] = ("ENV-*",)
    signatures: list[str] = field(default_factory=list)

    def requirement(self, tr_id: str) -> ToolRequirement:
        return next(t for t in self.tool_requirements if t.id == tr_id)


def _need(table: dict[str, Any], key: str, where: str, path: Path, kind: type = str) -> Any:
    if key not in table:
        raise QualificationError(f"missing key {key!r}", where=f"{path}: {where}")
    value = table[key]
    if not isinstance(value, kind) or (kind is str and not value.strip()):
        what = "a non-empty string" if kind is str else f"a {kind.__name__}"
        raise QualificationError(f"{key} must be {what}", where=f"{path}: {where}")
    return value


def _strings(table: dict[str, Any], key: str, where: str, path: Path,
             required: bool = True) -> tuple[str, ...]:
    if key not in table and not required:
        return ()
    value = _need(table, key, where, path, list)
    if not all(isinstance(v, str) and v.strip() for v in value):
        raise QualificationError(f"{key} must be a list of non-empty strings",
                                 where=f"{path}: {where}")
    return tuple(value)


def _entries(data: dict[str, Any], key: str, path: Path, keys: tuple[str, ...]
             ) -> list[dict[str, str]]:
    out = []
    for i, e in enumerate(data.get(key, [])):
        for k in keys:
            _need(e, k, f"{key}[{i}]", path)
        out.append({k: str(v) for k, v in e.items()})
    return out


def _tables(data: dict[str, Any], key: str, path: Path) -> list[tuple[str, dict[str, Any]]]:
    """``[[key]]`` entries with their id, each checked to have a unique ``id`` like TR-1."""
    out: list[tuple[str, dict[str, Any]]] = []
    for i, e in enumerate(data.get(key, [])):
        if not isinstance(e, dict):
            raise QualificationError("must be a table", where=f"{path}: {key}[{i}]")
        rid = _need(e, "id", f"{key}[{i}]", path)
        where = f"{key} {rid}"
        if not _ID.match(rid):
            raise QualificationError(f"id {rid!r} is not like UC-1 / TR-2",
                                     where=f"{path}: {key}[{i}]")
        if rid in (r for r, _ in out):
            raise QualificationError(f"id {rid!r} appears twice", where=f"{path}: {where}")
        out.append((where, e))
    return out


def check_evidence(ref: str, where: str, path: Path) -> None:
    """An evidence reference of a tool requirement: a known kind, a test path that exists."""
    kind, _, arg = ref.partition(":")
    if kind not in EVIDENCE_KINDS:
        raise QualificationError(f"evidence {ref!r}: kind must be one of "
                                 f"{', '.join(EVIDENCE_KINDS)}", where=f"{path}: {where}")
    if kind == "regression":
        if arg:
            raise QualificationError(f"evidence {ref!r}: 'regression' takes no argument",
                                     where=f"{path}: {where}")
        return
    if not arg:
        raise QualificationError(f"evidence {ref!r}: {kind}: needs an argument",
                                 where=f"{path}: {where}")
    if kind == "test" and not (REPO / arg).exists():
        raise QualificationError(f"evidence {ref!r}: no such test file or folder in the "
                                 "repository", where=f"{path}: {where}")
    if kind == "config" and arg not in CONFIG_EVIDENCE:
        raise QualificationError(f"evidence {ref!r}: config: is one of "
                                 f"{', '.join(CONFIG_EVIDENCE)}", where=f"{path}: {where}")
    if kind == "result" and arg not in RESULT_EVIDENCE:
        raise QualificationError(f"evidence {ref!r}: result: is one of "
                                 f"{', '.join(RESULT_EVIDENCE)}", where=f"{path}: {where}")


def _use_cases(data: dict[str, Any], path: Path, trs: set[str]) -> list[UseCase]:
    out = []
    for where, e in _tables(data, "use_case", path):
        ti, td = (_need(e, k, where, path) for k in ("tool_impact", "tool_detection"))
        tcl = _need(e, "tcl", where, path)
        if (ti, td) not in TCL:
            raise QualificationError(f"tool_impact {ti!r} / tool_detection {td!r}: expected "
                                     "TI1 or TI2 and TD1, TD2 or TD3", where=f"{path}: {where}")
        if TCL[ti, td] != tcl:
            raise QualificationError(f"tcl is {tcl} but {ti} with {td} gives {TCL[ti, td]} "
                                     "(ISO 26262-8 Table 3)", where=f"{path}: {where}")
        reqs = _strings(e, "requirements", where, path)
        for r in reqs:
            if r not in trs:
                raise QualificationError(f"requirements: {r!r} is not a tool_requirement",
                                         where=f"{path}: {where}")
        out.append(UseCase(
            id=e["id"], name=_need(e, "name", where, path), text=_need(e, "text", where, path),
            tool_impact=ti, tool_impact_rationale=_need(e, "tool_impact_rationale", where, path),
            tool_detection=td,
            tool_detection_rationale=_need(e, "tool_detection_rationale", where, path),
            tcl=tcl, requirements=reqs))
    if not out:
        raise QualificationError("no [[use_case]] entries", where=str(path))
    return out


def _tool_requirements(data: dict[str, Any], path: Path) -> list[ToolRequirement]:
    out = []
    for where, e in _tables(data, "tool_requirement", path):
        ev = _strings(e, "evidence", where, path)
        also = _strings(e, "verified_by", where, path, False)
        for ref in (*ev, *also):
            check_evidence(ref, where, path)
        bad = [r for r in also if not r.startswith("test:")]
        if bad:
            raise QualificationError(f"verified_by: {', '.join(bad)}: only test: references",
                                     where=f"{path}: {where}")
        out.append(ToolRequirement(id=e["id"], text=_need(e, "text", where, path),
                                   evidence=ev, verified_by=also,
                                   abnormal_operation=bool(e.get("abnormal_operation", False))))
    return out


def _malfunctions(data: dict[str, Any], path: Path, trs: set[str]) -> list[Malfunction]:
    out = []
    for where, e in _tables(data, "malfunction", path):
        reqs = _strings(e, "requirements", where, path)
        bad = [r for r in reqs if r not in trs]
        if bad:
            raise QualificationError(f"requirements: {', '.join(bad)} not a tool_requirement",
                                     where=f"{path}: {where}")
        out.append(Malfunction(id=e["id"], name=_need(e, "name", where, path),
                               effect=_need(e, "effect", where, path),
                               detection=_need(e, "detection", where, path),
                               requirements=reqs))
    return out


def load_anomalies(path: str | Path | None = None, use_cases: set[str] | None = None
                   ) -> list[Anomaly]:
    """The known anomalies (default ``reports/known_anomalies.toml``); ``use_cases``: the ids
    an anomaly may name."""
    path = Path(path) if path is not None else DEFAULT_ANOMALIES
    data = read_toml(path, "known anomalies", QualificationError)
    out = []
    for where, e in _tables(data, "anomaly", path):
        ucs = _strings(e, "use_cases", where, path)
        if use_cases is not None:
            bad = [u for u in ucs if u not in use_cases]
            if bad:
                raise QualificationError(f"use_cases: {', '.join(bad)} not a use case of the "
                                         "qualification data", where=f"{path}: {where}")
        status = _need(e, "status", where, path)
        if status not in ("open", "closed"):
            raise QualificationError(f"status is {status!r}, expected 'open' or 'closed'",
                                     where=f"{path}: {where}")
        out.append(Anomaly(id=e["id"], title=_need(e, "title", where, path),
                           text=_need(e, "text", where, path),
                           workaround=_need(e, "workaround", where, path), use_cases=ucs,
                           status=status, since=str(_need(e, "since", where, path)),
                           requirements=_strings(e, "requirements", where, path, False),
                           deviation=str(e.get("deviation", ""))))
    return out


def load_qualification(path: str | Path | None = None, anomalies: str | Path | None = None
                       ) -> Qualification:
    """Read and check the qualification data (default: the repository's docs/) and the known
    anomalies (default: reports/known_anomalies.toml)."""
    path = Path(path) if path is not None else DEFAULT_QUALIFICATION
    if not path.is_file():
        raise QualificationError("qualification data not found", where=str(path))
    data = read_toml(path, "qualification data", QualificationError)
    doc = _need(data, "document", "top level", path, dict)
    for k in ("title", "id_prefix", "revision"):
        _need(doc, k, "[document]", path)
    tool = _need(data, "tool", "top level", path, dict)
    _need(tool, "name", "[tool]", path)
    safety = _need(data, "safety", "top level", path, dict)
    for k in ("item", "asil", "asil_rationale", "output_use", "method", "method_rationale"):
        _need(safety, k, "[safety]", path)
    scenarios = {}
    for i, e in enumerate(data.get("scenario", [])):
        stem = _need(e, "stem", f"scenario[{i}]", path)
        scenarios[stem] = ScenarioInfo(
            stem=stem, label=_need(e, "label", f"scenario[{i}]", path),
            paper=bool(e.get("paper", False)), compare_with=e.get("compare_with"),
            compare_metrics=tuple(e.get("compare_metrics", ())),
            explanation=str(e.get("explanation", "")))
    trs = _tool_requirements(data, path)
    ids = {t.id for t in trs}
    ucs = _use_cases(data, path, ids)
    val = data.get("validation", {})
    env = _strings(val, "environment_checks", "[validation]", path, False) if isinstance(
        val, dict) else ()
    anomalies_path = Path(anomalies) if anomalies is not None else DEFAULT_ANOMALIES
    return Qualification(
        path=path, document=doc, tool=tool, scenarios=scenarios,
        safety={k: str(v) for k, v in safety.items()}, use_cases=ucs,
        not_intended=_entries(data, "not_intended", path, ("text",)),
        tool_requirements=trs, malfunctions=_malfunctions(data, path, ids),
        limitations=_entries(data, "limitation", path, ("id", "text")),
        anomalies=load_anomalies(anomalies_path, {u.id for u in ucs}),
        anomalies_path=anomalies_path, environment_checks=env or ("ENV-*",),
        signatures=[str(s) for s in doc.get("signatures", ["Author", "Reviewer", "Approval"])])
