"""``scmil validate`` family "verdict chain": the judgement the V&V report shows is the right one.

Against the TI2 failure mode of a verification tool (a wrong verdict):

- monitor known answers: the STL monitor (rtamt, reports/stl.py) gives the analytic robustness
  of formulas on synthetic signals (``always(|x| <= c)``: c - max|x|; a band; an event window);
- for every scenario of a results folder (``--results``): each recorded verdict's independent
  monitor agrees with it (a disagreement fails this check), and the verdicts judged again from
  the recorded ``timeseries.csv`` with the same settings are the recorded ones (status and
  measured value, bit for bit): what ``metrics.json`` says follows from the data beside it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.validation.common import timed
from reports.html import Row, Section

_DT = 0.01


def _stl_cases() -> list[tuple[str, str, dict[str, np.ndarray], float]]:
    t = np.round(np.arange(0.0, 10.0 + _DT / 2, _DT), 10)
    ay = 4.2 * np.sin(t)
    peak = float(np.max(np.abs(ay)))
    step = np.where(t >= 3.0, 1.0, 0.0)
    return [
        ("always |x| <= c: c - max|x|", "always(abs(ay) <= 6)", {"time": t, "ay": ay},
         6.0 - peak),
        ("band: min(max|x| - a, b - max|x|)",
         "(eventually(abs(ay) >= 4)) and (always(abs(ay) <= 6))", {"time": t, "ay": ay},
         min(peak - 4.0, 6.0 - peak)),
        ("event window: a step at 3 s seen within [{t_intention}, +1]",
         "eventually[{t_intention}:{t_intention+1}](LoHA >= 0.7)",
         {"time": t, "LoHA": np.where(t >= 3.5, 1.0, 0.0), "intention": step}, 0.3),
        ("event window too short: the step is missed",
         "eventually[{t_intention}:{t_intention+0.4}](LoHA >= 0.7)",
         {"time": t, "LoHA": np.where(t >= 3.5, 1.0, 0.0), "intention": step}, -0.7),
    ]


def _monitor_rows() -> list[Row]:
    from reports import stl

    rows = []
    for k, (text, formula, s, expected) in enumerate(_stl_cases(), 1):
        got = stl.evaluate(formula, s, stl.events(s)).robustness
        ok = math.isfinite(got) and abs(got - expected) <= 1e-9
        rows.append(timed(Row(
            id=f"VC-STL-{k}", text=f"STL monitor known answer: {text}", measured=f"{got:.6g}",
            limit=f"{expected:.6g} ± 1e-9", status="pass" if ok else "fail",
            reason="" if ok else f"robustness {got!r}, expected {expected!r}",
            evidence=formula)))
    return rows


def _scenario_rows(folder: Path) -> list[Row]:
    from reports.judge import judge_run
    from reports.results import load_scenario
    from reports.timeseries import read_timeseries

    res = load_scenario(folder)
    stem = folder.name
    disagree = [v.id for v in res.verdicts if (v.monitor or {}).get("agrees") is False]
    unchecked = [v.id for v in res.verdicts if (v.monitor or {}).get("agrees") is None]
    rows = [timed(Row(
        id=f"VC-{stem}-MONITOR", text=f"{stem}: the independent monitor agrees with every "
        "verdict", measured=f"{len(res.verdicts) - len(disagree)} of {len(res.verdicts)} agree",
        limit="all", status="fail" if disagree else "pass",
        reason=f"disagree: {', '.join(disagree)}" if disagree else "",
        evidence=(f"no independent check possible for {', '.join(unchecked)}" if unchecked
                  else "STL (rtamt) or a second implementation for each")))]
    j = res.run.get("judging") or {}
    series = read_timeseries(folder / "timeseries.csv")
    _m, _r, again = judge_run([v.id for v in res.verdicts], series, scenario=stem,
                              lane_width=float(j.get("lane_width", 3.5)),
                              window=str(j.get("metrics_window", "all")),
                              settle_time=float(j.get("settle_time", 0.0)),
                              complete=res.run_error is None, monitor=False)
    by = {v.id: v for v in again.verdicts}
    differ = []
    for v in res.verdicts:
        w = by.get(v.id)
        same_value = (v.measured is None and w.measured is None) or (
            v.measured is not None and w.measured is not None
            and (v.measured == w.measured or (math.isnan(v.measured) and math.isnan(w.measured))))
        if w is None or w.status != v.status or not same_value:
            differ.append(v.id)
    why = ""
    if differ:
        from reports.judge import judged_with

        now, then = judged_with(), res.judged_with or {}
        changed = [k.replace("_sha256", "") for k in ("catalogue_sha256", "register_sha256")
                   if then.get(k) != now[k]]
        why = (f" (the {' and the '.join(changed)} changed since the run: re-run it)"
               if changed else "")
    rows.append(timed(Row(
        id=f"VC-{stem}-REJUDGE", text=f"{stem}: judged again from timeseries.csv, every "
        "verdict and value is the recorded one", measured=f"{len(differ)} differ",
        limit="0 differ", status="fail" if differ else "pass",
        reason=f"differ: {', '.join(differ)}{why}" if differ else "",
        evidence="reports.judge.judge_run on the recorded series")))
    return rows


def check_verdict_chain(results: Path | None) -> Section:
    rows = _monitor_rows()
    notes = []
    if results is None:
        notes.append("no results folder given (--results): the recorded verdicts were not "
                     "checked")
    else:
        from reports.results import scenario_folders

        for folder in scenario_folders(results):
            if folder.name == "validation":
                continue
            rows += _scenario_rows(folder)
    return Section(anchor="verdict-chain", title="Verdict chain", rows=rows, notes=notes,
                   description=("The verdicts are right: the STL monitor on known answers, "
                                "the independent monitor against every recorded verdict, "
                                "and each results folder's verdicts judged again from its "
                                "own time series."))
