"""Requirements catalogue (``reports/requirements.toml``) and the verdicts judged against it.

Every acceptance criterion of the closed loop is written once, in the catalogue; scenario files
name the IDs they must meet, the runner measures the metrics and calls :func:`evaluate`, and the
reports trace each verdict back to its requirement. Bad catalogue entries are refused with the
file, the requirement ID and the offending key, before anything is judged.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.inputs import number, read_toml

DEFAULT_CATALOGUE = Path(__file__).with_name("requirements.toml")

OPS = ("<=", ">=", "<", ">", "between")
_REQUIRED_KEYS = ("id", "scenario", "text", "metric", "op", "limit", "source")
_KNOWN_KEYS = set(_REQUIRED_KEYS) | {"unit", "paper", "paper_note"}
_OP_TEXT = {"<=": "≤", ">=": "≥", "<": "<", ">": ">"}


class CatalogueError(UserError):
    """The requirements catalogue is malformed (names file, requirement and key)."""


class UnknownRequirementError(UserError, KeyError):
    """A requirement ID is not in the catalogue."""

    def __str__(self) -> str:  # KeyError would print the repr with quotes
        return str(self.args[0]) if self.args else "unknown requirement"


Limit = float | tuple[float, float]


@dataclass(frozen=True)
class Requirement:
    id: str
    scenario: str
    text: str
    metric: str
    op: str
    limit: Limit
    unit: str = ""
    #: where the criterion comes from: the paper's section / figure, or "project"
    source: str = "project"
    #: the value the paper reports (in ``unit``), when it reports a number
    paper: float | None = None
    #: the paper's claim in words, when it gives no number (e.g. "< 1.5 ms")
    paper_note: str = ""

    @property
    def from_paper(self) -> bool:
        """True when the paper reports a value or a claim this requirement reproduces."""
        return self.paper is not None or bool(self.paper_note)

    def check(self, value: float) -> bool:
        """True when ``value`` meets the requirement (NaN never does)."""
        if math.isnan(value):
            return False
        if self.op == "between":
            low, high = self.limit  # type: ignore[misc]
            return low <= value <= high
        limit = float(self.limit)  # type: ignore[arg-type]
        return {
            "<=": value <= limit,
            ">=": value >= limit,
            "<": value < limit,
            ">": value > limit,
        }[self.op]

    def limit_text(self) -> str:
        """Human form of the criterion, e.g. ``≥ 0.9`` or ``between 8 and 15 N·m``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.op == "between":
            low, high = self.limit  # type: ignore[misc]
            return f"between {_fmt(low)} and {_fmt(high)}{unit}"
        return f"{_OP_TEXT[self.op]} {_fmt(self.limit)}{unit}"  # type: ignore[arg-type]


@dataclass(frozen=True)
class Verdict:
    id: str
    text: str
    metric: str
    measured: float | None
    op: str
    limit: Limit
    unit: str
    passed: bool
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict: NaN/inf measured values become ``None`` (with the reason kept)."""
        d = asdict(self)
        if isinstance(self.limit, tuple):
            d["limit"] = list(self.limit)
        if d["measured"] is not None and not math.isfinite(d["measured"]):
            d["measured"] = None
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "verdict") -> Verdict:
        """Inverse of :meth:`to_dict`; ``where`` names the source in errors."""
        missing = [k for k in ("id", "metric", "op", "limit", "passed") if k not in d]
        if missing:
            raise ValueError(f"{where}: missing key(s) {', '.join(missing)}")
        if d["op"] not in OPS:
            raise ValueError(f"{where}: op {d['op']!r} is not one of {', '.join(OPS)}")
        limit = d["limit"]
        if d["op"] == "between":
            if not isinstance(limit, list | tuple) or len(limit) != 2:
                raise ValueError(f"{where}: limit must be [low, high] for op 'between'")
            limit = tuple(number(v, f"{where}: limit") for v in limit)
        else:
            limit = number(limit, f"{where}: limit")
        if not isinstance(d["passed"], bool):
            raise ValueError(f"{where}: passed must be true or false, got {d['passed']!r}")
        measured = d.get("measured")
        return cls(
            id=str(d["id"]),
            text=str(d.get("text", "")),
            metric=str(d["metric"]),
            measured=None if measured is None else float(measured),
            op=str(d["op"]),
            limit=limit,
            unit=str(d.get("unit", "")),
            passed=bool(d["passed"]),
            reason=str(d.get("reason", "")),
        )

    def limit_text(self) -> str:
        return Requirement(self.id, "", self.text, self.metric, self.op, self.limit,
                           self.unit).limit_text()

    def measured_text(self) -> str:
        if self.measured is None or not math.isfinite(self.measured):
            return "—"
        unit = f" {self.unit}" if self.unit else ""
        return f"{_fmt(self.measured)}{unit}"


def _fmt(x: float) -> str:
    x = float(x)
    if not math.isfinite(x):  # inf (e.g. "never reached") and NaN print as such
        return str(x)
    if x == int(x) and abs(x) < 1e6:
        return str(int(x))
    return f"{x:.4g}"


def _number(value: Any, where: str) -> float:
    return number(value, where, CatalogueError)  # finite: a NaN limit would never judge


def _check_metric(name: str, label: str) -> None:
    from reports.metrics import HIL_METRIC_NAMES, METRIC_NAMES

    if name not in METRIC_NAMES | HIL_METRIC_NAMES:
        close = difflib.get_close_matches(name, sorted(METRIC_NAMES), n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise CatalogueError(f"{label}: key 'metric': {name!r} is not a metric reports/"
                             f"metrics.py measures{hint}; known: {', '.join(sorted(METRIC_NAMES))}")


def _parse_requirement(entry: Any, index: int, path: Path) -> Requirement:
    if not isinstance(entry, dict):
        raise CatalogueError(f"{path}: requirement #{index + 1} is not a table")
    rid = entry.get("id")
    label = f"{path}: requirement {rid!r}" if isinstance(rid, str) else (
        f"{path}: requirement #{index + 1}")
    for key in _REQUIRED_KEYS:
        if key not in entry:
            raise CatalogueError(f"{label}: missing key {key!r}")
    unknown = sorted(set(entry) - _KNOWN_KEYS)
    if unknown:
        raise CatalogueError(f"{label}: unknown key(s) {', '.join(map(repr, unknown))}")
    for key in ("id", "scenario", "text", "metric", "unit", "source", "paper_note"):
        if key in entry and (not isinstance(entry[key], str) or (
                key not in ("unit", "paper_note") and not entry[key].strip())):
            raise CatalogueError(f"{label}: key {key!r} must be a non-empty string")
    _check_metric(entry["metric"], label)
    op = entry["op"]
    if op not in OPS:
        raise CatalogueError(f"{label}: key 'op' is {op!r}, expected one of {', '.join(OPS)}")
    raw = entry["limit"]
    if op == "between":
        if not isinstance(raw, list) or len(raw) != 2:
            raise CatalogueError(f"{label}: key 'limit' must be [low, high] for op 'between'")
        low, high = (_number(v, f"{label}: key 'limit'") for v in raw)
        if low > high:
            raise CatalogueError(f"{label}: key 'limit' has low {low} > high {high}")
        limit: Limit = (low, high)
    else:
        limit = _number(raw, f"{label}: key 'limit'")
        if not math.isfinite(limit):
            raise CatalogueError(f"{label}: key 'limit' must be finite")
    paper = None
    if "paper" in entry:
        paper = _number(entry["paper"], f"{label}: key 'paper'")
        if not math.isfinite(paper):
            raise CatalogueError(f"{label}: key 'paper' must be finite")
    req = Requirement(id=entry["id"], scenario=entry["scenario"], text=entry["text"],
                      metric=entry["metric"], op=op, limit=limit, unit=entry.get("unit", ""),
                      source=entry["source"], paper=paper,
                      paper_note=entry.get("paper_note", ""))
    if paper is not None and not req.check(paper):
        raise CatalogueError(f"{label}: key 'paper': the paper's value {_fmt(paper)} is outside "
                             f"the acceptance band ({req.limit_text()})")
    return req


def load_catalogue(path: str | Path | None = None) -> dict[str, Requirement]:
    """Read and validate a catalogue; returns requirements by ID, in file order."""
    path = Path(path) if path is not None else DEFAULT_CATALOGUE
    data = read_toml(path, "requirements catalogue", CatalogueError)
    unknown = sorted(set(data) - {"requirement"})
    if unknown:
        raise CatalogueError(f"{path}: unknown top-level key(s) {', '.join(map(repr, unknown))}")
    entries = data.get("requirement")
    if not isinstance(entries, list) or not entries:
        raise CatalogueError(f"{path}: no [[requirement]] entries")
    catalogue: dict[str, Requirement] = {}
    for i, entry in enumerate(entries):
        req = _parse_requirement(entry, i, path)
        if req.id in catalogue:
            raise CatalogueError(f"{path}: requirement {req.id!r}: duplicate id")
        catalogue[req.id] = req
    return catalogue


def lookup(ids: Iterable[str], catalogue: Mapping[str, Requirement] | None = None
           ) -> list[Requirement]:
    """The requirements for ``ids``; an unknown ID is an error naming every unknown one."""
    catalogue = load_catalogue() if catalogue is None else catalogue
    ids = list(ids)
    unknown = [i for i in ids if i not in catalogue]
    if unknown:
        raise UnknownRequirementError(
            f"unknown requirement ID(s) {', '.join(map(repr, unknown))}; "
            f"the catalogue has {', '.join(catalogue)}")
    return [catalogue[i] for i in ids]


def evaluate(ids: list[str], metrics: Mapping[str, float],
             catalogue: Mapping[str, Requirement] | None = None) -> list[Verdict]:
    """Judge the measured ``metrics`` against the requirements ``ids``.

    A metric that is missing, not a number or NaN gives a failed verdict with the reason, never
    an exception: a run that could not measure something has not met the requirement.
    """
    verdicts = []
    for req in lookup(ids, catalogue):
        raw = metrics.get(req.metric)
        reason = ""
        measured: float | None
        if req.metric not in metrics:
            measured, passed, reason = None, False, f"metric {req.metric!r} was not measured"
        elif isinstance(raw, bool) or not isinstance(raw, int | float):
            measured, passed = None, False
            reason = f"metric {req.metric!r} is not a number: {raw!r}"
        else:
            measured = float(raw)
            passed = req.check(measured)
            if math.isnan(measured):
                reason = f"metric {req.metric!r} is NaN (could not be measured in this run)"
            elif not passed:
                reason = f"measured {_fmt(measured)}, required {req.limit_text()}"
        verdicts.append(Verdict(id=req.id, text=req.text, metric=req.metric, measured=measured,
                                op=req.op, limit=req.limit, unit=req.unit, passed=passed,
                                reason=reason))
    return verdicts


def ids_for_scenario(scenario: str, catalogue: Mapping[str, Requirement] | None = None
                     ) -> list[str]:
    """IDs of the catalogue entries written for scenario ``scenario`` (its file stem)."""
    catalogue = load_catalogue() if catalogue is None else catalogue
    return [r.id for r in catalogue.values() if r.scenario == scenario]
