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
#: what a requirement is for (docs/architecture.md, "Verdicts"): ``functional`` must hold for
#: every driver and every variation (sweeps judge these); ``reproduction`` is one of the
#: paper's numbers, judged on the nominal driver of the bundled scenario; ``timing`` is a
#: computation-time claim (judged in the report and the benchmarks; `scmil run --gate` may
#: leave it out of the exit status); ``input`` checks the scenario's scripted input, not the loop
KINDS = ("functional", "reproduction", "timing", "input")
#: a verdict: met, not met, cannot be evaluated (never a pass), or not met but covered by an
#: approved entry of the deviation register (reports/deviations.toml)
STATUSES = ("pass", "fail", "not_evaluable", "deviation")
_REQUIRED_KEYS = ("id", "scenario", "text", "metric", "op", "limit", "source", "kind")
_KNOWN_KEYS = set(_REQUIRED_KEYS) | {"unit", "paper", "paper_note", "stl", "independent"}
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
    kind: str = "functional"
    #: the requirement as Signal Temporal Logic (rtamt syntax) over the recorded signals, with
    #: ``{event}`` / ``{event+offset}`` placeholders (reports/stl.py); "" when the property is
    #: not temporal (then ``independent`` names the second implementation that checks it)
    stl: str = ""
    #: name of the independent second implementation (reports/independent.py) for a
    #: requirement without an STL form
    independent: str = ""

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

    def margin(self, value: float) -> float:
        """Signed distance of ``value`` to the limit in the requirement's unit: > 0 inside
        (for a strict ``<`` / ``>`` a margin of 0 is outside), < 0 outside; NaN for NaN."""
        if math.isnan(value):
            return math.nan
        if self.op == "between":
            low, high = self.limit  # type: ignore[misc]
            return min(value - low, high - value)
        limit = float(self.limit)  # type: ignore[arg-type]
        return limit - value if self.op in ("<=", "<") else value - limit

    def limit_text(self) -> str:
        """Human form of the criterion, e.g. ``≥ 0.9`` or ``between 8 and 15 N·m``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.op == "between":
            low, high = self.limit  # type: ignore[misc]
            return f"between {_fmt(low)} and {_fmt(high)}{unit}"
        return f"{_OP_TEXT[self.op]} {_fmt(self.limit)}{unit}"  # type: ignore[arg-type]


@dataclass(frozen=True)
class Verdict:
    """One requirement judged on one run (by :mod:`reports.judge`, the one judge).

    ``status`` is the verdict; ``passed`` is True only for a met requirement and ``ok`` also
    for an accepted deviation (what the exit status and the gates use). ``window`` / ``t_instant``
    trace it to the signal, ``margin`` is the signed distance to the limit (unit of the
    requirement), ``monitor`` the independent check (STL robustness by rtamt, or a second
    implementation) and whether it agrees with the status.
    """

    id: str
    text: str
    metric: str
    measured: float | None
    op: str
    limit: Limit
    unit: str
    status: str
    reason: str = ""
    kind: str = "functional"
    deviation: str | None = None
    window: tuple[float, float] | None = None
    t_instant: float | None = None
    margin: float | None = None
    #: {"method": "stl" | "second implementation" | "none", "formula": ..., "robustness":
    #:  ..., "agrees": bool | None, "note": ...}
    monitor: Mapping[str, Any] | None = None
    #: s of CPU spent judging this verdict (metric share + monitor), for JUnit case times
    eval_s: float = 0.0

    @property
    def passed(self) -> bool:
        return self.status == "pass"

    @property
    def ok(self) -> bool:
        """Does not fail a gate: met, or not met under an approved deviation."""
        return self.status in ("pass", "deviation")

    def status_text(self) -> str:
        """PASS, FAIL, NOT EVALUABLE or ACCEPTED DEVIATION (DEV-n), as every output says it."""
        if self.status == "deviation":
            return f"ACCEPTED DEVIATION ({self.deviation})"
        return {"pass": "PASS", "fail": "FAIL", "not_evaluable": "NOT EVALUABLE"}[self.status]

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dict: non-finite numbers become ``None`` (with the reason kept)."""
        d = asdict(self)
        d["passed"] = self.passed
        if isinstance(self.limit, tuple):
            d["limit"] = list(self.limit)
        for key in ("measured", "margin", "t_instant"):
            if d[key] is not None and not math.isfinite(d[key]):
                d[key] = None
        if self.window is not None:
            d["window"] = [w if math.isfinite(w) else None for w in self.window]
        if self.monitor is not None:  # JSON has no NaN / inf: None, or "inf" / "-inf"
            d["monitor"] = {k: (None if math.isnan(v) else ("inf" if v > 0 else "-inf"))
                            if isinstance(v, float) and not math.isfinite(v) else v
                            for k, v in self.monitor.items()}
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "verdict") -> Verdict:
        """Inverse of :meth:`to_dict`; ``where`` names the source in errors. A verdict written
        before verdicts had a ``status`` takes it from ``passed``."""
        missing = [k for k in ("id", "metric", "op", "limit") if k not in d]
        if "status" not in d and "passed" not in d:
            missing.append("status")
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
        if "status" in d:
            status = d["status"]
            if status not in STATUSES:
                raise ValueError(f"{where}: status {status!r} is not one of "
                                 f"{', '.join(STATUSES)}")
        else:
            if not isinstance(d["passed"], bool):
                raise ValueError(f"{where}: passed must be true or false, got {d['passed']!r}")
            status = "pass" if d["passed"] else "fail"
        if status == "deviation" and not d.get("deviation"):
            raise ValueError(f"{where}: status 'deviation' without a deviation id")

        def opt(key: str) -> float | None:
            v = d.get(key)
            if v is None:
                return None
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ValueError(f"{where}: {key} is not a number: {v!r}")
            return float(v)

        window = d.get("window")
        if window is not None:
            if not isinstance(window, list | tuple) or len(window) != 2:
                raise ValueError(f"{where}: window must be [start, end]")
            window = tuple(math.nan if w is None else float(w) for w in window)
        monitor = d.get("monitor")
        if monitor is not None and not isinstance(monitor, Mapping):
            raise ValueError(f"{where}: monitor must be an object")
        return cls(
            id=str(d["id"]), text=str(d.get("text", "")), metric=str(d["metric"]),
            measured=opt("measured"), op=str(d["op"]), limit=limit,
            unit=str(d.get("unit", "")), status=status, reason=str(d.get("reason", "")),
            kind=str(d.get("kind", "functional")), deviation=d.get("deviation") or None,
            window=window, t_instant=opt("t_instant"), margin=opt("margin"),
            monitor=dict(monitor) if monitor is not None else None,
            eval_s=float(d.get("eval_s") or 0.0),
        )

    def limit_text(self) -> str:
        return Requirement(self.id, "", self.text, self.metric, self.op, self.limit,
                           self.unit).limit_text()

    def measured_text(self) -> str:
        if self.measured is None or math.isnan(self.measured):
            return "—"
        unit = f" {self.unit}" if self.unit else ""
        return f"{_fmt(self.measured)}{unit}"

    def margin_text(self) -> str:
        if self.margin is None or not math.isfinite(self.margin):
            return "—"
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.margin:+.3g}{unit}"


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
    for key in ("id", "scenario", "text", "metric", "unit", "source", "paper_note", "kind",
                "stl", "independent"):
        if key in entry and (not isinstance(entry[key], str) or (
                key not in ("unit", "paper_note", "stl", "independent")
                and not entry[key].strip())):
            raise CatalogueError(f"{label}: key {key!r} must be a non-empty string")
    if entry["kind"] not in KINDS:
        raise CatalogueError(f"{label}: key 'kind' is {entry['kind']!r}, expected one of "
                             f"{', '.join(KINDS)}")
    stl, independent = entry.get("stl", ""), entry.get("independent", "")
    if not stl and not independent:
        raise CatalogueError(f"{label}: give the requirement's STL form (key 'stl') or, for a "
                             "property that is not temporal, key 'independent' naming its "
                             "second implementation")
    if stl:
        from reports.stl import check_formula

        check_formula(stl, f"{label}: key 'stl'", CatalogueError)
    if independent:
        from reports.independent import check_name

        check_name(independent, f"{label}: key 'independent'", CatalogueError)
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
                      paper_note=entry.get("paper_note", ""), kind=entry["kind"],
                      stl=stl, independent=independent)
    if paper is not None and not req.check(paper):
        raise CatalogueError(f"{label}: key 'paper': the paper's value {_fmt(paper)} is outside "
                             f"the acceptance band ({req.limit_text()})")
    return req


_cache: dict[tuple[str, int, int], dict[str, Requirement]] = {}


def load_catalogue(path: str | Path | None = None) -> dict[str, Requirement]:
    """Read and validate a catalogue; returns requirements by ID, in file order. A file read
    before and unchanged since (same path, size and mtime) is not parsed again: checking its
    STL forms costs rtamt a parse each, and a run, a sweep worker or a report loads it often."""
    path = Path(path) if path is not None else DEFAULT_CATALOGUE
    try:
        st = path.stat()
        key: tuple[str, int, int] | None = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        key = None  # read_toml names the problem
    if key is not None and key in _cache:
        return dict(_cache[key])
    catalogue = _load_catalogue(path)
    if key is not None:
        _cache[key] = catalogue
    return dict(catalogue)


def _load_catalogue(path: Path) -> dict[str, Requirement]:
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


def check_metric(req: Requirement, metrics: Mapping[str, float],
                 reasons: Mapping[str, str] | None = None) -> tuple[float | None, str, str]:
    """``(measured, status, reason)`` of ``req`` on the measured ``metrics``: the metric part
    of the one judge (:mod:`reports.judge`). Missing, not a number or NaN is "not evaluable"
    with the reason (``reasons`` from :func:`reports.metrics.compute_metrics`), never a pass;
    inf ("never reached") is a measured value and judged as such."""
    raw = metrics.get(req.metric)
    if req.metric not in metrics:
        return None, "not_evaluable", f"metric {req.metric!r} was not measured"
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        return None, "not_evaluable", f"metric {req.metric!r} is not a number: {raw!r}"
    measured = float(raw)
    if math.isnan(measured):
        why = (reasons or {}).get(req.metric) or "could not be measured in this run"
        return measured, "not_evaluable", f"not evaluable: {why}"
    if req.check(measured):
        return measured, "pass", ""
    unit = f" {req.unit}" if req.unit else ""
    shown = "never reached (inf)" if math.isinf(measured) else f"{_fmt(measured)}{unit}"
    return measured, "fail", f"measured {shown}, required {req.limit_text()}"


def evaluate(ids: list[str], metrics: Mapping[str, float],
             catalogue: Mapping[str, Requirement] | None = None) -> list[Verdict]:
    """The verdicts of ``ids`` on ``metrics`` alone (no series: no trace, no monitor, no
    deviation register): :func:`reports.judge.judge` with what it has. Kept for callers that
    have metrics only (HiL deadline figures, tests)."""
    from reports.judge import judge_metrics

    return judge_metrics(ids, metrics, catalogue)


def ids_for_scenario(scenario: str, catalogue: Mapping[str, Requirement] | None = None
                     ) -> list[str]:
    """IDs of the catalogue entries written for scenario ``scenario`` (its file stem)."""
    catalogue = load_catalogue() if catalogue is None else catalogue
    return [r.id for r in catalogue.values() if r.scenario == scenario]
