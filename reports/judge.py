"""The one judge: every verdict of the tool is computed here, once, and every output shows it.

``scmil run`` (and the sweep workers, the HiL session) call :func:`judge_run` on the recorded
series; it measures the metrics (:mod:`reports.metrics`), checks each requirement against its
limit (:func:`reports.requirements.check_metric`), traces it to the signal (window, instant,
margin), runs the independent monitor (the requirement's STL form with rtamt,
:mod:`reports.stl`, or its second implementation, :mod:`reports.independent`) and applies the
deviation register (:mod:`reports.deviations`). ``metrics.json`` stores the result; the report,
``summary.json``, JUnit and the exit status read it from there and judge nothing again.

Rules (docs/architecture.md, "Verdicts"):

- a metric that cannot be evaluated is ``not_evaluable`` with the reason, never a pass;
- a run that did not complete cannot pass a requirement: a verdict that would pass on its
  partial series is ``not_evaluable``; a failure stays a failure;
- a failed verdict inside the analysed range of an approved, unexpired deviation becomes
  ``deviation`` (shown as "accepted deviation (DEV-n)"); nothing else changes a status;
- the monitor's verdict is compared with the status: a disagreement is recorded on the verdict
  (``monitor.agrees`` false) and fails ``scmil validate``'s verdict-chain check; it does not
  change the status, which belongs to the catalogue's metric.
"""

from __future__ import annotations

import datetime as dt
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from reports.deviations import DEFAULT_REGISTER, Deviation, load_register
from reports.requirements import (
    DEFAULT_CATALOGUE,
    Requirement,
    Verdict,
    check_metric,
    load_catalogue,
    lookup,
)

#: scenario-level status: every verdict met; met apart from accepted deviations; not met
#: (a verdict failed or could not be evaluated, or the run did not complete)
SCENARIO_STATUSES = ("pass", "accepted", "fail")


@dataclass
class Judgement:
    """The verdicts of one run and what they were judged with."""

    verdicts: list[Verdict]
    complete: bool
    catalogue: str  # repo-relative path or name of the catalogue
    register: str
    deviations: dict[str, Deviation] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return scenario_status(self.verdicts, self.complete)

    @property
    def ok(self) -> bool:
        return self.status != "fail"


def scenario_status(verdicts: Sequence[Verdict], complete: bool = True,
                    kinds: Iterable[str] | None = None) -> str:
    """``pass`` / ``accepted`` / ``fail`` of a set of verdicts (only those of ``kinds`` when
    given, e.g. ``scmil run --gate``)."""
    sel = [v for v in verdicts if kinds is None or v.kind in set(kinds)]
    if not complete or any(not v.ok for v in sel):
        return "fail"
    return "accepted" if any(v.status == "deviation" for v in sel) else "pass"


def status_word(status: str) -> str:
    """How every output names a scenario status."""
    return {"pass": "PASS", "accepted": "PASS WITH ACCEPTED DEVIATIONS", "fail": "FAIL"}[status]


_registers: dict[str, dict[str, Deviation]] = {}


def register(path: Path | None = None, catalogue: Mapping[str, Requirement] | None = None
             ) -> dict[str, Deviation]:
    """The deviation register (cached per path: the sweep workers judge thousands of runs)."""
    p = str(path or DEFAULT_REGISTER)
    if p not in _registers:
        _registers[p] = load_register(p, catalogue)
    return _registers[p]


def _monitor(req: Requirement, status: str, measured: float | None,
             series: Mapping[str, np.ndarray] | None, ev: Mapping[str, float]
             ) -> dict[str, Any]:
    """The independent check of one verdict: method, formula or implementation, its value,
    and whether it agrees: it finds a pass exactly when the metric does (a monitor that cannot
    evaluate finds no pass)."""
    from reports import independent, stl

    if series is None:
        return {"method": "none", "agrees": None, "note": "no recorded series"}
    if req.stl:
        res = stl.evaluate(req.stl, series, ev)
        sat = res.satisfied
        return {"method": "stl", "formula": res.formula, "robustness": res.robustness,
                "satisfied": sat, "agrees": (sat is True) == (status == "pass"),
                "note": res.note}
    if req.independent in independent.NOT_FROM_SERIES:
        return {"method": "none", "implementation": req.independent, "agrees": None,
                "note": independent.NOT_FROM_SERIES[req.independent]}
    value = independent.IMPLEMENTATIONS[req.independent](series, ev)
    sat = None if math.isnan(value) else req.check(value)
    diff = (None if measured is None or not math.isfinite(value) or not math.isfinite(measured)
            else value - measured)
    return {"method": "second implementation", "implementation": req.independent,
            "value": value, "satisfied": sat, "agrees": (sat is True) == (status == "pass"),
            "difference": diff}


def _trace(req: Requirement, traces: Mapping[str, Any]) -> tuple[tuple[float, float] | None,
                                                                 float | None]:
    tr = traces.get(req.metric)
    if tr is None:
        return None, None
    return (float(tr.window[0]), float(tr.window[1])), tr.t_extreme


def judge(ids: Sequence[str], metrics: Mapping[str, float], *,
          catalogue: Mapping[str, Requirement] | None = None,
          series: Mapping[str, np.ndarray] | None = None, scenario: str = "",
          reasons: Mapping[str, str] | None = None, traces: Mapping[str, Any] | None = None,
          events: Mapping[str, float] | None = None, complete: bool = True,
          deviations: Mapping[str, Deviation] | None = None, monitor: bool = True,
          today: dt.date | None = None) -> list[Verdict]:
    """The verdicts of ``ids`` (see the module docstring for the rules)."""
    cat = load_catalogue() if catalogue is None else catalogue
    today = today or dt.date.today()
    out = []
    for req in lookup(ids, cat):
        t0 = time.thread_time()
        measured, status, reason = check_metric(req, metrics, reasons)
        if not complete and status == "pass":
            status, reason = "not_evaluable", ("the run did not complete: a pass on its partial "
                                               "series is no evidence")
        deviation = None
        if status == "fail":
            for d in (deviations or {}).values():
                covered, why = d.covers(scenario, req.id, measured, today)
                if covered:
                    status, deviation = "deviation", d.id
                    reason = f"accepted deviation {d.id}: {reason}"
                    break
                if why:
                    reason = f"{reason} ({why})"
        window, instant = _trace(req, traces or {})
        margin = req.margin(measured) if measured is not None else None
        mon = (_monitor(req, status, measured, series, events or {}) if monitor
               else {"method": "none", "agrees": None, "note": "monitor not run"})
        out.append(Verdict(id=req.id, text=req.text, metric=req.metric, measured=measured,
                           op=req.op, limit=req.limit, unit=req.unit, status=status,
                           reason=reason, kind=req.kind, deviation=deviation, window=window,
                           t_instant=instant, margin=margin, monitor=mon,
                           eval_s=time.thread_time() - t0))
    return out


def judge_metrics(ids: Sequence[str], metrics: Mapping[str, float],
                  catalogue: Mapping[str, Requirement] | None = None) -> list[Verdict]:
    """Verdicts from metrics alone (no series, no register): for values measured elsewhere
    (the HiL session's deadline figures)."""
    return judge(ids, metrics, catalogue=catalogue, monitor=False)


def scenario_ids(requirements: Sequence[str], stem: str,
                 catalogue: Mapping[str, Requirement]) -> list[str]:
    """What a scenario is judged on: the IDs its file lists, then every other catalogue entry
    written for its stem (so nothing written for it goes unjudged)."""
    ids = list(requirements)
    ids += [r.id for r in catalogue.values() if r.scenario == stem and r.id not in ids]
    return ids


def judge_run(ids: Sequence[str], series: Mapping[str, np.ndarray], *, scenario: str,
              lane_width: float = 3.5, window: str = "all", settle_time: float = 0.0,
              complete: bool = True, catalogue_path: Path | None = None,
              register_path: Path | None = None, monitor: bool = True
              ) -> tuple[dict[str, float], dict[str, str], Judgement]:
    """Metrics, their not-evaluable reasons and the judgement of one recorded run."""
    from reports import stl
    from reports.metrics import compute_metrics, metric_traces

    cat = load_catalogue(catalogue_path)
    devs = register(register_path, cat)
    reasons: dict[str, str] = {}
    if len(series.get("time", ())) < 2:
        metrics: dict[str, float] = {}
        traces: dict[str, Any] = {}
        ev: dict[str, float] = {}
        complete = False
    else:
        metrics = compute_metrics(series, lane_width=lane_width, window=window,
                                  settle_time=settle_time, reasons=reasons)
        traces = metric_traces(series, window=window, settle_time=settle_time)
        ev = stl.events(series, window, settle_time, lane_width)
    verdicts = judge(ids, metrics, catalogue=cat, series=series if ev else None,
                     scenario=scenario, reasons=reasons, traces=traces, events=ev,
                     complete=complete, deviations=devs, monitor=monitor)
    return metrics, reasons, Judgement(verdicts, complete,
                                       _name(catalogue_path or DEFAULT_CATALOGUE),
                                       _name(register_path or DEFAULT_REGISTER), dict(devs))


def _name(path: Path) -> str:
    from reports.evidence import shown_path

    return shown_path(path, Path(__file__).resolve().parents[1])


def judged_with(catalogue_path: Path | None = None, register_path: Path | None = None
                ) -> dict[str, str]:
    """What a run's verdicts were judged with (metrics.json ``judged_with``): the catalogue
    and the deviation register by path and sha256, and the date (deviations expire)."""
    from harness.inputs import sha256_file

    cat = Path(catalogue_path or DEFAULT_CATALOGUE)
    reg = Path(register_path or DEFAULT_REGISTER)
    return {"catalogue": _name(cat), "catalogue_sha256": sha256_file(cat),
            "register": _name(reg), "register_sha256": sha256_file(reg),
            "date": dt.date.today().isoformat()}
