"""Traceability of a verdict to the signal: requirement → source → scenario → signals → window
→ metric → value with unit → limit → verdict, and the instant of the extreme.

The signals, window and instant come from :func:`reports.metrics.metric_traces` on the recorded
time series; the requirement's source and rationale from the catalogue when it has them (read
with ``.get``: the catalogue's schema may carry them or not).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from reports.metrics import METRIC_SIGNALS, MetricTrace
from reports.requirements import Requirement, Verdict


@dataclass
class TraceRow:
    """One verdict row of the report, traced to its signal."""

    id: str
    text: str
    source: str
    rationale: str
    scenario: str
    signals: str
    window: str
    metric: str
    measured: str
    t_extreme: str
    limit: str
    status: str  # pass | fail | not_evaluable | deviation | n/a (the run's own row)
    reason: str = ""
    kind: str = ""
    margin: str = "—"
    deviation: str = ""
    #: the independent monitor: "STL ρ = +0.72 N·m (agrees)", "second implementation ..."
    monitor: str = "—"
    monitor_agrees: bool | None = None
    status_text: str = ""

    def to_dict(self) -> dict[str, str]:
        return dict(vars(self))


def catalogue_extras(path: str | Path) -> dict[str, dict[str, Any]]:
    """Raw catalogue entries by ID (every key, also those :class:`Requirement` does not keep:
    ``source``, ``rationale``, paper values ...)."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return {}
    return {str(e.get("id")): e for e in data.get("requirement", []) if isinstance(e, dict)}


def _source(req: Requirement | None, extra: Mapping[str, Any]) -> tuple[str, str]:
    src = getattr(req, "source", None) or extra.get("source") or ""
    why = getattr(req, "rationale", None) or extra.get("rationale") or ""
    return str(src), str(why)


def window_text(tr: MetricTrace | tuple[float, float] | None) -> str:
    if tr is None:
        return "—"
    a, b = tr if isinstance(tr, tuple) else tr.window
    if math.isnan(a):
        return "— (event did not happen)"
    return f"{a:.2f} – {b:.2f} s"


def monitor_text(v: Verdict) -> str:
    """The independent monitor of a verdict in one line (value, unit, agreement)."""
    mon = v.monitor or {}
    method = mon.get("method")
    agree = {True: "agrees", False: "DISAGREES", None: "n/a"}[mon.get("agrees")]
    unit = f" {v.unit}" if v.unit else ""
    if method == "stl":
        rob = mon.get("robustness")
        if rob is None or (isinstance(rob, float) and math.isnan(rob)):
            return f"STL not evaluable: {mon.get('note') or 'no value'} ({agree})"
        if isinstance(rob, str):  # "inf" / "-inf" from JSON
            return f"STL ρ = {rob} ({agree})"
        return f"STL ρ = {rob:+.4g} ({agree})"
    if method == "second implementation":
        val = mon.get("value")
        shown = "not evaluable" if val is None or (isinstance(val, float) and math.isnan(val)) \
            else f"{val:.4g}{unit}"
        return f"{mon.get('implementation')}: {shown} ({agree})"
    return f"none: {mon.get('note') or 'not recorded'}"


def trace_rows(verdicts: list[Verdict], traces: Mapping[str, MetricTrace], scenario: str,
               catalogue: Mapping[str, Requirement], extras: Mapping[str, Mapping[str, Any]]
               ) -> list[TraceRow]:
    rows = []
    for v in verdicts:
        tr = traces.get(v.metric)
        src, why = _source(catalogue.get(v.id), extras.get(v.id, {}))
        sigs = tr.signals if tr else METRIC_SIGNALS.get(v.metric, ())
        window = v.window if v.window is not None else (tr.window if tr else None)
        instant = v.t_instant if v.window is not None else (tr.t_extreme if tr else None)
        rows.append(TraceRow(
            id=v.id, text=v.text, source=src, rationale=why, scenario=scenario,
            signals=", ".join(sigs) or "—", window=window_text(window), metric=v.metric,
            measured=v.measured_text(),
            t_extreme=f"{instant:.2f} s" if instant is not None else "—",
            limit=v.limit_text(), status=v.status, reason=v.reason, kind=v.kind,
            margin=v.margin_text(), deviation=v.deviation or "", monitor=monitor_text(v),
            monitor_agrees=(v.monitor or {}).get("agrees"), status_text=v.status_text()))
    return rows


def _limits(v: Verdict) -> tuple[float, ...]:
    return tuple(v.limit) if isinstance(v.limit, tuple) else (float(v.limit),)


def marks_for(verdicts: list[Verdict], traces: Mapping[str, MetricTrace],
              series: Mapping[str, np.ndarray]) -> list[Any]:
    """Figure marks (:class:`reports.figures.Mark`) of the verdicts: the limit in the unit of
    the signal (an |x| limit on the side of the extreme) and the extreme's instant."""
    from reports.figures import Mark

    out = []
    for v in verdicts:
        tr = traces.get(v.metric)
        if tr is None or not tr.signals:
            continue
        sig = tr.signals[0]
        if sig not in series:
            continue
        limits: tuple[float, ...] = ()
        if "_abs_" in v.metric and tr.t_extreme is not None:
            k = int(np.clip(np.searchsorted(series["time"], tr.t_extreme - 1e-9), 0,
                            len(series["time"]) - 1))
            sign = -1.0 if series[sig][k] < 0 else 1.0
            limits = tuple(sign * lim for lim in _limits(v))
        elif v.metric.startswith(("min_", "losa_min", "losa_final", "losa_initial",
                                  "loha_max")):
            limits = _limits(v)
        out.append(Mark(signal=sig, label=v.id, limits=limits, t=tr.t_extreme))
    return out
