"""Tool-qualification data (``docs/qualification.toml``): document fields, scenario labels and
order, intended use, tool impact / detection, known limitations.

The wording lives in the TOML, next to the docs, so a reviewer edits it without touching code;
this module only reads and checks it (a missing key names the file and the key).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from harness.errors import UserError

DEFAULT_QUALIFICATION = Path(__file__).resolve().parents[1] / "docs" / "qualification.toml"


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


@dataclass
class Qualification:
    path: Path
    document: dict[str, Any]
    tool: dict[str, Any]
    scenarios: dict[str, ScenarioInfo]
    use_cases: list[dict[str, str]]
    not_intended: list[dict[str, str]]
    confidence: dict[str, str]
    limitations: list[dict[str, str]]
    signatures: list[str] = field(default_factory=list)


def _need(table: dict[str, Any], key: str, where: str, path: Path, kind: type = str) -> Any:
    if key not in table:
        raise QualificationError(f"missing key {key!r}", where=f"{path}: {where}")
    if not isinstance(table[key], kind):
        raise QualificationError(f"{key} must be a {kind.__name__}", where=f"{path}: {where}")
    return table[key]


def _entries(data: dict[str, Any], key: str, path: Path, keys: tuple[str, ...]
             ) -> list[dict[str, str]]:
    out = []
    for i, e in enumerate(data.get(key, [])):
        for k in keys:
            _need(e, k, f"{key}[{i}]", path)
        out.append({k: str(v) for k, v in e.items()})
    return out


def load_qualification(path: str | Path | None = None) -> Qualification:
    """Read and check the qualification data (default: the repository's docs/)."""
    path = Path(path) if path is not None else DEFAULT_QUALIFICATION
    if not path.is_file():
        raise QualificationError("qualification data not found", where=str(path))
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise QualificationError(f"not valid TOML ({exc})", where=str(path)) from None
    doc = _need(data, "document", "top level", path, dict)
    for k in ("title", "id_prefix", "revision"):
        _need(doc, k, "[document]", path)
    tool = _need(data, "tool", "top level", path, dict)
    _need(tool, "name", "[tool]", path)
    conf = _need(data, "confidence", "top level", path, dict)
    for k in ("tool_impact", "tool_impact_rationale", "tool_detection",
              "tool_detection_rationale", "tool_confidence_level"):
        _need(conf, k, "[confidence]", path)
    scenarios = {}
    for i, e in enumerate(data.get("scenario", [])):
        stem = _need(e, "stem", f"scenario[{i}]", path)
        scenarios[stem] = ScenarioInfo(
            stem=stem, label=_need(e, "label", f"scenario[{i}]", path),
            paper=bool(e.get("paper", False)), compare_with=e.get("compare_with"),
            compare_metrics=tuple(e.get("compare_metrics", ())),
            explanation=str(e.get("explanation", "")))
    return Qualification(
        path=path, document=doc, tool=tool, scenarios=scenarios,
        use_cases=_entries(data, "use_case", path, ("id", "text")),
        not_intended=_entries(data, "not_intended", path, ("text",)),
        confidence={k: str(v) for k, v in conf.items()},
        limitations=_entries(data, "limitation", path, ("id", "text")),
        signatures=[str(s) for s in doc.get("signatures", ["Author", "Reviewer", "Approval"])])
