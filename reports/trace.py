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
    status: str  # pass | fail | n/a
    reason: str = ""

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


def window_text(tr: MetricTrace | None) -> str:
    if tr is None:
        return "—"
    a, b = tr.window
    if math.isnan(a):
        return "— (event did not happen)"
    return f"{a:.2f} – {b:.2f} s"


def trace_rows(verdicts: list[Verdict], traces: Mapping[str, MetricTrace], scenario: str,
               catalogue: Mapping[str, Requirement], extras: Mapping[str, Mapping[str, Any]]
               ) -> list[TraceRow]:
    rows = []
    for v in verdicts:
        tr = traces.get(v.metric)
        src, why = _source(catalogue.get(v.id), extras.get(v.id, {}))
        sigs = tr.signals if tr else METRIC_SIGNALS.get(v.metric, ())
        rows.append(TraceRow(
            id=v.id, text=v.text, source=src, rationale=why, scenario=scenario,
            signals=", ".join(sigs) or "—", window=window_text(tr), metric=v.metric,
            measured=v.measured_text(),
            t_extreme=f"{tr.t_extreme:.2f} s" if tr and tr.t_extreme is not None else "—",
            limit=v.limit_text(), status="pass" if v.passed else "fail", reason=v.reason))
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
