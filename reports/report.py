"""``scmil report RESULTS_DIR [--out DIR] [--pdf]``: the V&V report of a results folder.

Writes ``report.html`` (one self-contained document: page 1 with document id, revision, the
tool's qualification status per use case, the controller's result against its requirements and
the paper, tool identification and signature fields; summary verdict; the paper's scenarios
S1-S3 first, then the project's own, each with its verdicts traced to the signal and its plots;
each requirement once with its verdicts; the ISO 26262-8 §11 chapter with the embedded
validation, regression and abnormal-operation (``--tests``) evidence; the configuration index;
one provenance block), ``report.pdf`` with ``--pdf`` (the same document, print CSS,
WeasyPrint), ``junit.xml`` (one test case per requirement), ``summary.json`` and the figures
(``figures/<stem>_figure4.{png,svg}``, ``figures/<stem>_birds_eye.{png,svg}``) into ``--out``
(default: the results folder). It reads results only; it never runs a simulation.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import math
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from harness.inputs import sha256_file
from harness.outputs import atomic_path, atomic_write_text, prepare_out_dir
from reports import reproduction
from reports.can_trace import can_sections
from reports.document import environment as document_env
from reports.document import (
    provenance_rows,
    qualification_context,
    requirements_table,
    tool_rows,
)
from reports.evidence import (
    Evidence,
    load_regression,
    load_validation,
    rel_link,
    shown_path,
)
from reports.html import flatten, write_html
from reports.junit import (
    NOT_EVALUABLE,
    NOT_MEASURED,
    Case,
    Suite,
    failure_message,
    read_junit,
    write_junit,
)
from reports.metrics import MetricTrace, metric_traces
from reports.qualification import Qualification, ScenarioInfo, load_qualification
from reports.qualification_case import load_tests
from reports.requirements import DEFAULT_CATALOGUE, Requirement, load_catalogue
from reports.results import ScenarioResult, load_results
from reports.sweep_results import is_sweep
from reports.timeseries import Series, read_timeseries, read_units
from reports.trace import TraceRow, catalogue_extras, marks_for, trace_rows

NOT_RECORDED = "not recorded"
RUN_ID = "RUN"
RUN_TEXT = "The simulation ran to its end (no unit failed)"
LANE_WIDTH = 3.5  # m, when the run does not record it (figures.LANE_WIDTH; no matplotlib here)


def _get(data: Mapping[str, Any], *paths: str) -> Any:
    """First value found among dotted key ``paths`` (run.json writers differ in nesting)."""
    for p in paths:
        node: Any = data
        for key in p.split("."):
            if not isinstance(node, Mapping) or key not in node:
                break
            node = node[key]
        else:
            return node
    return None


def _text(value: Any) -> str:
    if value is None:
        return NOT_RECORDED
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value)


# --- one scenario ----------------------------------------------------------------------------


@dataclass
class Figure:
    caption: str
    png: str  # base64, embedded
    svg_link: str  # relative to the report
    png_link: str


@dataclass
class ScenarioView:
    res: ScenarioResult
    info: ScenarioInfo
    anchor: str
    title: str
    rows: list[TraceRow]
    figures: list[Figure] = field(default_factory=list)
    comparison: dict[str, Any] | None = None
    controller_on: bool = True
    traces: dict[str, MetricTrace] = field(default_factory=dict)

    @property
    def warnings(self) -> list[tuple[str, str]]:
        """The run's warnings (run.json), as :func:`traceability` lists them."""
        return dict(traceability(self.res.run)).get("Warnings", [])

    @property
    def status(self) -> str:
        """The judge's scenario status (pass / accepted / fail); n/a without requirements."""
        if not self.rows:
            return "n/a"
        return self.res.status

    @property
    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.rows)
                for s in ("pass", "fail", "not_evaluable", "deviation", "n/a")}


def _judging(run: Mapping[str, Any]) -> tuple[float, str, float]:
    """(lane width, metrics window, settle time) the run was judged with."""
    j = run.get("judging") or {}
    lane = j.get("lane_width")
    if lane is None:
        for key, value in flatten({"scenario": run.get("scenario") or {},
                                   "parameters": run.get("parameters") or {}}):
            if key.split(".")[-1] == "lane_width":
                lane = value
                break
    try:
        lane = float(lane) if lane is not None else LANE_WIDTH
    except (TypeError, ValueError):
        lane = LANE_WIDTH
    if not (math.isfinite(lane) and 1.0 <= lane <= 10.0):  # a plausible lane, else the default
        lane = LANE_WIDTH
    return lane, str(j.get("metrics_window", "all")), float(j.get("settle_time", 0.0))


def _controller_on(run: Mapping[str, Any]) -> bool:
    enabled = _get(run, "parameters.SharedController.controller_enabled")
    return enabled is None or float(enabled) != 0.0


def _figures(res: ScenarioResult, series: Series, marks: list[Any], lane: float,
             controller_on: bool, fig_dir: Path, out: Path) -> list[Figure]:
    """Figure-4 and bird's-eye plots, PNG + SVG; redrawn only when their inputs changed
    (the key: time series hash, marks, lane width, controller flag, figures module)."""
    import reports.figures as figmod

    key = hashlib.sha256(repr((sha256_file(res.timeseries), marks, lane, controller_on,
                               res.run.get("scenario", {}).get("name"),
                               sha256_file(figmod.__file__))).encode()).hexdigest()
    fig4 = fig_dir / f"{res.stem}_figure4.png"
    bird = fig_dir / f"{res.stem}_birds_eye.png"
    stamp = fig_dir / f"{res.stem}.key"
    files = (fig4, fig4.with_suffix(".svg"), bird, bird.with_suffix(".svg"))
    if not (stamp.is_file() and stamp.read_text() == key and all(p.is_file() for p in files)):
        title = str(res.run.get("scenario", {}).get("name") or res.stem)
        figmod.plot_figure4(series, fig4, title=title, lane_width=lane, marks=marks,
                            controller_on=controller_on)
        figmod.plot_birds_eye(series, bird, title=f"{title}: bird's-eye view (axes not to "
                              "scale)", lane_width=lane, controller_on=controller_on)
        stamp.write_text(key)
    caps = ("Figure-4 layout: trajectory, torques (the MPC's applied share LoSA·T_mpc), "
            "LoHA/LoSA, lateral error, lateral acceleration, TTC with the left-lane vehicle; "
            "dashed grey: requirement limits, triangles: the instants of the extremes",
            "Bird's-eye view: lanes, ego path (colour: LoSA), traffic, markers every 2 s")
    # Figure 4 (its top row is the trajectory) is embedded; the bird's-eye view, the same
    # trajectory larger, is linked (its own PNG + SVG files)
    return [Figure(cap, base64.b64encode(p.read_bytes()).decode("ascii") if embed else "",
                   rel_link(p.with_suffix(".svg"), out), rel_link(p, out))
            for cap, p, embed in zip(caps, (fig4, bird), (True, False), strict=True)]


def deviation_rows(results: list[ScenarioResult]) -> list[dict[str, Any]]:
    """The deviation register (reports/deviations.toml) as the document lists it: each entry
    with the verdicts of these results it covers (measured value, limit), or why none does."""
    from reports.deviations import load_register

    used: dict[str, list[str]] = {}
    for r in results:
        for v in r.verdicts:
            if v.deviation:
                used.setdefault(v.deviation, []).append(
                    f"{r.stem}: {v.measured_text()}, required {v.limit_text()}")
    stems = {r.stem for r in results}
    rows = []
    for d in load_register().values():
        if d.id in used:
            covers = used[d.id]
        elif d.scenario in stems:
            covers = ["not used by these results: the requirement passes here (remove the entry "
                      "once it passes for good)"]
        else:
            covers = [f"scenario {d.scenario} is not in these results"]
        rows.append({**d.to_dict(), "covers": covers})
    return rows


def _cached(fig_dir: Path, name: str, key_parts: tuple[Any, ...], draw: Any,
            svg: bool = True) -> Path:
    """``fig_dir/name.png`` (+ ``.svg``) drawn by ``draw(png, svg_or_None)`` unless a ``.key``
    file says the same inputs drew it already (time series hashes, verdicts, figures module)."""
    import reports.figures as figmod

    png = fig_dir / f"{name}.png"
    key = hashlib.sha256(repr((*key_parts, sha256_file(figmod.__file__))).encode()).hexdigest()
    stamp = fig_dir / f"{name}.key"
    files = (png, png.with_suffix(".svg")) if svg else (png,)
    if not (stamp.is_file() and stamp.read_text() == key and all(p.is_file() for p in files)):
        draw(png, png.with_suffix(".svg") if svg else None)
        stamp.write_text(key)
    return png


def paper_figure(views: list[ScenarioView], fig_dir: Path, out: Path) -> Figure | None:
    """The paper's Figure 4 as S1 | S2 | S3 side by side (reports.figures.plot_paper_figure4):
    shared rows, judged windows shaded, limits labelled once, failures and accepted deviations
    marked at their instants. None without the three paper scenarios' results."""
    from reports.figures import paper_panel, plot_paper_figure4

    paper = [v for v in views if v.info.paper]
    if len(paper) < 2:
        return None
    key = tuple((sha256_file(v.res.timeseries), [d.to_dict() for d in v.res.verdicts],
                 v.info.label) for v in paper)

    def draw(png: Path, svg: Path | None) -> None:
        panels = [paper_panel(read_timeseries(v.res.timeseries), v.title, v.res.verdicts,
                              metrics_window=_judging(v.res.run)[1]) for v in paper]
        plot_paper_figure4(panels, png, svg)

    png = _cached(fig_dir, "paper_figure4", key, draw)
    return Figure("The paper's Figure 4, reproduced: " + " | ".join(v.info.label for v in paper)
                  + " side by side (rows: LoHA/LoSA, torques with the MPC's applied share "
                  "LoSA·T_mpc, ay, e_y, wheel angle, wheel rate); shaded: judged windows; "
                  "dashed: requirement limits; X: failed, diamond: accepted deviation",
                  base64.b64encode(png.read_bytes()).decode("ascii"),
                  rel_link(png.with_suffix(".svg"), out), rel_link(png, out))


def regression_figures(results_dir: Path, views: list[ScenarioView], fig_dir: Path,
                       out: Path) -> list[Figure]:
    """Each regressed signal against its baseline and tube, the worst margin marked
    (reports.figures.plot_regression); embedded for every scenario with a signal outside its
    tube and for the first of the paper's, linked for the others (the PDF stays short)."""
    from reports.figures import plot_regression
    from reports.regress import REPO_BASELINES, regression_traces

    try:
        traces = regression_traces(results_dir)
    except (OSError, ValueError) as exc:  # a bad baseline is regress's error to report
        return [Figure(f"regression figures not drawn: {exc}", "", "", "")]
    first = next((v.res.stem for v in views if v.info.paper), None)
    figs = []
    for stem, tr in traces.items():
        key = (stem, sha256_file(results_dir / stem / "timeseries.csv"),
               sha256_file(REPO_BASELINES / f"{stem}.csv"),
               sha256_file(REPO_BASELINES / "tolerances.toml"))
        png = _cached(fig_dir, f"{stem}_regression", key,
                      lambda p, svg, stem=stem, tr=tr: plot_regression(stem, tr, p, svg),
                      svg=False)
        out_of = [x.signal for x in tr if not x.verdict.passed]
        cap = (f"{stem}: {len(tr)} signals against their baselines and tubes (top: result, "
               "baseline, tube; below: result − baseline inside the tube's half-widths; the "
               "worst margin marked), " + (f"outside: {', '.join(out_of)}" if out_of
                                           else "all inside"))
        embed = stem == first or bool(out_of)
        figs.append(Figure(cap, base64.b64encode(png.read_bytes()).decode("ascii")
                           if embed else "", "", rel_link(png, out)))
    return figs


def _unit_of(metric: str, catalogue: Mapping[str, Requirement], units: Mapping[str, str],
             signals: tuple[str, ...]) -> str:
    for req in catalogue.values():
        if req.metric == metric and req.unit:
            return req.unit
    if signals and units.get(signals[0]):
        return units[signals[0]].replace("N.m", "N·m").replace("m/s2", "m/s²")
    return ""


def _fmt(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "—"
    return f"{x:.4g}"


def comparison(view: ScenarioView, other: ScenarioView, catalogue: Mapping[str, Requirement]
               ) -> dict[str, Any]:
    """Side-by-side metrics of a baseline and the scenario it is the baseline of."""
    units = read_units(view.res.timeseries)
    rows = []
    for m in view.info.compare_metrics:
        a, b = view.res.metrics.get(m), other.res.metrics.get(m)
        tr = view.traces.get(m) or other.traces.get(m)
        unit = _unit_of(m, catalogue, units, tr.signals if tr else ())
        ratio = (f"{b / a:.2f}" if a not in (None, 0.0) and b is not None
                 and math.isfinite(a) and math.isfinite(b) else "—")
        rows.append({"metric": m, "signals": ", ".join(tr.signals) if tr else "—",
                     "unit": unit, "this": _fmt(a), "other": _fmt(b), "ratio": ratio})
    return {"this": view.info.label, "other": other.info.label, "other_anchor": other.anchor,
            "rows": rows}


def _title(label: str, name: str) -> str:
    """"S1 high risk: overtaking, high collision risk" from the label and the scenario's name
    (the name's own label prefix, e.g. "S1 ", is not repeated)."""
    if name.startswith(label):
        return name
    first = label.split()[0] if label.split() else ""
    if first and name.startswith(first + " "):
        name = name[len(first) + 1:]
    return f"{label}: {name}"


def scenario_view(res: ScenarioResult, info: ScenarioInfo, catalogue: Mapping[str, Requirement],
                  extras: Mapping[str, Mapping[str, Any]], fig_dir: Path, out: Path
                  ) -> ScenarioView:
    series = read_timeseries(res.timeseries)
    lane, window, settle = _judging(res.run)
    traces = metric_traces(series, window=window, settle_time=settle)
    rows = trace_rows(res.verdicts, traces, info.label, catalogue, extras)
    if res.run_error:
        rows.insert(0, TraceRow(id=RUN_ID, text=RUN_TEXT, source="scmil", rationale="",
                                scenario=info.label, signals="—", window="—",
                                metric="run.json completed", measured="aborted", t_extreme="—",
                                limit="completed", status="fail", reason=res.run_error))
    on = _controller_on(res.run)
    marks = marks_for(res.verdicts, traces, series)
    view = ScenarioView(res=res, info=info, anchor=res.stem,
                        title=_title(info.label, str(res.run.get("scenario", {}).get("name")
                                                     or res.stem)), rows=rows, controller_on=on,
                        traces=traces)
    view.figures = _figures(res, series, marks, lane, on, fig_dir, out)
    return view


# --- order, provenance, tool identification --------------------------------------------------


def traceability(run: Mapping[str, Any]) -> list[tuple[str, list[tuple[str, str]]]]:
    """One run.json as labelled groups: provenance, FMUs, and the warnings the run coped with
    (FMU diagnostics, fast path off, ...), which the report shows in the scenario's section."""
    groups = [
        ("Provenance", [(k, _text(_get(run, k))) for k in ("git.commit", "git.dirty", "date",
                                                            "scenario.path",
                                                            "scenario.sha256")]),
        ("FMUs", [(f"{name}.{key}", _text(info.get(key)))
                  for name, info in (run.get("fmus") or {}).items() if isinstance(info, Mapping)
                  for key in ("path", "sha256", "guid")]),
    ]
    warnings = run.get("warnings")
    if warnings:
        groups.append(("Warnings", [(f"warning {i}", _text(w))
                                    for i, w in enumerate(warnings, 1)]))
    return groups



def ordered(results: list[ScenarioResult], catalogue: Mapping[str, Requirement],
            qual: Qualification) -> list[tuple[ScenarioResult, ScenarioInfo]]:
    """The paper's scenarios first in catalogue order, then the project's own (catalogue order,
    then as listed in the qualification data, then by name)."""
    first = {}
    for i, req in enumerate(catalogue.values()):
        first.setdefault(req.scenario, i)
    listed = list(qual.scenarios)

    def info(r: ScenarioResult) -> ScenarioInfo:
        if r.stem in qual.scenarios:
            return qual.scenarios[r.stem]
        return ScenarioInfo(stem=r.stem, label=str(r.run.get("scenario", {}).get("name")
                                                   or r.stem))

    def key(r: ScenarioResult) -> tuple[int, float, int, str]:
        return (0 if info(r).paper else 1, first.get(r.stem, math.inf),
                listed.index(r.stem) if r.stem in listed else len(listed), r.stem)

    return [(r, info(r)) for r in sorted(results, key=key)]


def provenance(views: list[ScenarioView]) -> tuple[list[tuple[str, str]],
                                                  list[tuple[str, list[str]]]]:
    """(rows common to every run, [(key, value per scenario)] for keys that differ), values as
    a reader wants them (reports/document.py); git, FMUs, versions and platform are in the
    tool identification and the configuration index."""
    return provenance_rows([v.res.run for v in views])


def tool_identification(views: list[ScenarioView], catalogue_path: Path,
                        validation: Evidence) -> list[tuple[str, str]]:
    """Tool, version, commit, dirty flag, FMUs (SHA-256, GUID), compiler, catalogue: from the
    runs, for page 1 (a value that differs between runs says so)."""
    return tool_rows([v.res.run for v in views], sha256_file(catalogue_path),
                     catalogue_path.name, validation.commit)


def _reproduction(results: list[ScenarioResult], catalogue: Mapping[str, Requirement]
                  ) -> str:
    """The "reproduction of the paper" table (reports/reproduction.py) as an HTML fragment;
    empty when no catalogue entry carries a paper value."""
    cpu = next((str(r.run.get("platform", {}).get("cpu")) for r in results
                if isinstance(r.run.get("platform"), dict) and r.run["platform"].get("cpu")), "")
    rows = reproduction.rows(catalogue, {r.stem: r.verdicts for r in results},
                             {r.stem: r.metrics for r in results}, cpu)
    return reproduction.html(rows) if rows else ""


# --- JUnit and summary -----------------------------------------------------------------------


#: JUnit suite names (docs/results-format.md, "JUnit"); a scenario's cases keep the class
#: ``scmil.<stem>`` the requirement matrix names them by (``scmil.<stem>.<ID>``)
SCENARIO_SUITE = "scmil.scenario."
VALIDATION_SUITE = "scmil.validation."
REGRESSION_SUITE = "scmil.regression."


def _recorded_eval_s(res: ScenarioResult) -> dict[str, float]:
    """Per requirement, the time its verdict took to evaluate (metrics.json ``eval_s``), for
    the verdicts that record it."""
    try:
        data = json.loads((res.folder / "metrics.json").read_text(encoding="utf-8"))
        return {str(v["id"]): float(v["eval_s"]) for v in data.get("verdicts", [])
                if isinstance(v, Mapping) and isinstance(v.get("eval_s"), int | float)}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _rationales() -> dict[str, str]:
    """Deviation id -> rationale, from the deviation register ({} when it cannot be read:
    the verdict's own reason is shown then)."""
    from harness.errors import UserError
    from reports.deviations import load_register

    try:
        return {k: d.rationale for k, d in load_register().items()}
    except (UserError, OSError):
        return {}


def _requirement_case(r: TraceRow, v: Any, res: ScenarioResult, eval_s: Mapping[str, float],
                      rationales: Mapping[str, str]) -> Case:
    """One requirement's verdict: pass; failure (values with units); not evaluable (failure
    of type not_evaluable with the reason); accepted deviation (skipped, naming it)."""
    status = str(getattr(v, "status", None) or r.status)
    measured, limit = r.measured, r.limit
    props = {"text": r.text, "measured": measured, "limit": limit, "t_extreme": r.t_extreme,
             "signals": r.signals, "window": r.window, "status": status,
             **({"source": r.source} if r.source else {})}
    margin = getattr(v, "margin", None)
    if isinstance(margin, int | float) and math.isfinite(margin):
        unit = f" {v.unit}" if getattr(v, "unit", "") else ""
        props["margin"] = f"{margin:.4g}{unit}"
    seconds = eval_s.get(r.id)
    if seconds is None and float(getattr(v, "eval_s", 0.0) or 0.0) > 0.0:
        seconds = float(v.eval_s)
    if seconds is None:
        props["time"] = NOT_MEASURED
    out = (f"{r.id}: {r.text}" + (f" (source: {r.source})" if r.source else "")
           + f"\nscenario {r.scenario} ({res.stem}); metric {r.metric} on {r.signals}, "
           f"window {r.window}: measured {measured} (extreme at {r.t_extreme}), "
           f"required {limit}" + (f", margin {props['margin']}" if "margin" in props else ""))
    case = Case(name=r.id, classname=f"scmil.{res.stem}", status="pass", time=seconds or 0.0,
                output=out, properties=props)
    if status == "deviation":
        dev = str(getattr(v, "deviation", None) or "DEV-?")
        props["deviation"] = dev
        case.status = "n/a"  # <skipped>: analysed and accepted, neither a pass nor a failure
        why = rationales.get(dev)  # None: register unreadable, the judge's reason names it
        case.message = (f"accepted deviation {dev}: {why} (measured {measured}, required "
                        f"{limit})" if why else
                        r.reason or f"accepted deviation {dev}: no rationale recorded")
    elif status in ("not_evaluable", "n/a"):
        case.status, case.failure_type = "fail", NOT_EVALUABLE
        case.message = f"not evaluable: {r.reason or 'no reason recorded'}"
        case.details = f"{out}\n{case.message}"
    elif status == "fail":
        case.status = "fail"
        case.message = failure_message(measured, limit, r.reason)
        case.details = f"{out}\n{case.message}"
    return case


def _run_case(view: ScenarioView) -> Case:
    """``RUN``: the simulation ran to its end, timed by the run's own wall time (run.json
    ``wall_time_s``); every scenario suite has it, so a scenario without requirements (the
    manual baseline) still reports its run."""
    res = view.res
    wall = res.run.get("wall_time_s")
    measured = isinstance(wall, int | float) and math.isfinite(wall)
    props = {"text": RUN_TEXT} if measured else {"text": RUN_TEXT, "time": NOT_MEASURED}
    if res.run_error:
        return Case(name=RUN_ID, classname=f"scmil.{res.stem}", status="error",
                    message=res.run_error, details=f"the run did not complete: {res.run_error}",
                    time=float(wall) if measured else 0.0, properties=props)
    return Case(name=RUN_ID, classname=f"scmil.{res.stem}", status="pass",
                time=float(wall) if measured else 0.0, properties=props,
                output=f"{RUN_TEXT}: completed in "
                       + (f"{float(wall):.3f} s of wall time" if measured else "(not timed)"))


def _scenario_suite(view: ScenarioView, catalogue_sha: str, rationales: Mapping[str, str]
                    ) -> Suite:
    res = view.res
    by_id = {v.id: v for v in res.verdicts}
    eval_s = _recorded_eval_s(res)
    cases = [_run_case(view)]
    cases += [_requirement_case(r, by_id.get(r.id), res, eval_s, rationales)
              for r in view.rows if r.id != RUN_ID]
    props = {"scenario": view.title, "scenario_sha256": _text(_get(res.run, "scenario.sha256")),
             "git_commit": _text(_get(res.run, "git.commit")),
             "git_dirty": _text(_get(res.run, "git.dirty")),
             "catalogue_sha256": catalogue_sha}
    for name, info in (res.run.get("fmus") or {}).items():
        if isinstance(info, Mapping):
            props[f"fmu.{name}.sha256"] = _text(info.get("sha256"))
            props[f"fmu.{name}.guid"] = _text(info.get("guid"))
    host = _get(res.run, "platform.node", "platform.hostname", "hostname")
    return Suite(name=f"{SCENARIO_SUITE}{res.stem}", cases=cases, properties=props,
                 timestamp=res.run.get("date"), hostname=str(host) if host else None)


def _evidence_suites(ev: Evidence, base: Path, prefix: str) -> list[Suite]:
    """The suites of ``scmil validate`` / ``scmil regress`` evidence, named ``<prefix><group>``:
    read from the JUnit file the report hashed (its own times, timestamps, hosts), else
    (only validation.json given) from the checks the report shows, untimed."""
    from xml.etree.ElementTree import ParseError

    path = next((base / f.link for f in ev.files if f.link.endswith(".xml")), None)
    suites: list[Suite] = []
    if path is not None and path.is_file():
        try:
            suites = read_junit(path)
        except ParseError:
            suites = []
    if not suites:
        groups: dict[str, list[Case]] = {}
        for c in ev.checks:
            groups.setdefault(c.group, []).append(Case(
                name=c.id, classname="", status=c.status if c.status in ("pass", "fail")
                else "n/a", message=c.reason if c.status == "n/a"
                else failure_message(c.measured, c.limit, c.reason),
                properties={"text": c.text, "measured": c.measured, "limit": c.limit,
                            "time": NOT_MEASURED}))
        suites = [Suite(name=g, cases=cs, time=0.0) for g, cs in groups.items()]
    for s in suites:  # one naming whichever writer (and version) made the file
        group = s.name
        for old in (prefix, "validate.", "regress."):
            group = group.removeprefix(old)
        s.name = f"{prefix}{_slug(group)}"
        for c in s.cases:
            c.classname = s.name
    return suites


def _slug(text: str) -> str:
    return "-".join("".join(ch if ch.isalnum() or ch in "_-" else " " for ch in text.lower())
                    .split()) or "checks"


def junit_suites(views: list[ScenarioView], uncovered: list[Requirement],
                 catalogue_sha: str, evidence: tuple[Evidence, ...] = (),
                 base: Path | None = None) -> list[Suite]:
    """The one JUnit file CI reads: a suite per scenario (``scmil.scenario.<stem>``: ``RUN``
    and a case per requirement), the catalogue's requirements not in these results under their
    scenario's name, then the validation (``scmil.validation.<family>``) and regression
    (``scmil.regression.<stem>``) evidence; ``base``: the folder the evidence links are
    relative to (the report's)."""
    rationales = _rationales()
    suites = [_scenario_suite(view, catalogue_sha, rationales) for view in views]
    by_name = {s.name: s for s in suites}
    for req in uncovered:  # named as the matrix names them: scmil.<scenario>.<ID>
        name = f"{SCENARIO_SUITE}{req.scenario}"
        why = (f"not judged by this run of {req.scenario!r} (its metrics.json has no verdict "
               "for it)" if name in by_name else
               f"scenario {req.scenario!r} is not in these results")
        if name not in by_name:
            by_name[name] = Suite(name=name, cases=[], properties={
                "scenario": req.scenario, "covered": "no: not in these results"})
            suites.append(by_name[name])
        by_name[name].cases.append(Case(
            name=req.id, classname=f"scmil.{req.scenario}", status="n/a", message=why,
            properties={"text": req.text, "limit": req.limit_text(), "time": NOT_MEASURED}))
    for ev in evidence:
        prefix = VALIDATION_SUITE if ev.kind == "validation" else REGRESSION_SUITE
        suites += _evidence_suites(ev, base or Path("."), prefix)
    return suites


def _overall(views: list[ScenarioView], evidence: list[Evidence]) -> str:
    """pass / accepted (every failure an accepted deviation) / fail, over the scenarios and
    the validation and regression evidence."""
    if any(v.res.status == "fail" for v in views) or any(
            e.status == "fail" for e in evidence):
        return "fail"
    return "accepted" if any(v.res.status == "accepted" for v in views) else "pass"


def overall_reasons(views: list[ScenarioView], evidence: list[Evidence]) -> list[str]:
    """Why the overall verdict is what it is: every failing or deviated requirement by id,
    every failed evidence kind (page 1 states these)."""
    out = []
    for v in views:
        for r in v.rows:
            if r.status in ("fail", "not_evaluable"):
                out.append(f"{v.info.label} {r.id}: {r.status_text or r.status} — {r.reason}")
            elif r.status == "deviation":
                out.append(f"{v.info.label} {r.id}: accepted deviation {r.deviation}")
        if v.res.run_error:
            out.append(f"{v.info.label}: the run did not complete: {v.res.run_error}")
    out += [f"{e.kind}: FAIL" for e in evidence if e.status == "fail"]
    return out


def summary(views: list[ScenarioView], uncovered: list[Requirement], results_rel: str,
            catalogue: dict[str, str], evidence: list[Evidence]) -> dict[str, Any]:
    return {
        "results": results_rel,
        "generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "status": _overall(views, evidence),
        "passed": all(v.res.passed for v in views),
        "reasons": overall_reasons(views, evidence),
        "catalogue": catalogue,
        "evidence": {e.kind: {"status": e.status, "counts": e.counts,
                              "files": [vars(f) for f in e.files], "note": e.note}
                     for e in evidence},
        "scenarios": {v.res.stem: {
            "label": v.info.label, "status": v.res.status, "passed": v.res.passed,
            "run_error": v.res.run_error, "judged_with": v.res.judged_with,
            "metrics": {k: (x if math.isfinite(x) else None) for k, x in v.res.metrics.items()},
            "verdicts": [d.to_dict() for d in v.res.verdicts],
            "trace": [r.to_dict() for r in v.rows],
            "notes": v.res.notes} for v in views},
        "not_covered": [r.id for r in uncovered],
    }


# --- the document ----------------------------------------------------------------------------





def render(context: Mapping[str, Any]) -> str:
    from reports.html import ENV

    return document_env(ENV).get_template("vv_report.html.j2").render(**context)


def write_report(results_dir: str | Path, out_dir: str | Path | None = None,
                 catalogue: Mapping[str, Requirement] | None = None, *,
                 catalogue_path: str | Path | None = None,
                 validation: str | Path | None = None, regression: str | Path | None = None,
                 qualification: str | Path | None = None, revision: str | None = None,
                 pdf: bool = False, tests: str | Path | None = None) -> dict[str, Path]:
    """Write the report files; returns their paths by kind (html, pdf, junit, summary)."""
    results_dir = Path(results_dir)
    out = Path(out_dir) if out_dir is not None else results_dir
    cat_path = Path(catalogue_path) if catalogue_path is not None else DEFAULT_CATALOGUE
    cat = load_catalogue(cat_path) if catalogue is None else catalogue
    qual = load_qualification(qualification)
    results = load_results(results_dir, cat)
    val = load_validation(validation, results_dir, out)
    reg = load_regression(regression, results_dir, out)
    junit_tests = load_tests(tests, results_dir, out)  # abnormal-operation suites (pytest)
    prepare_out_dir(out)  # before the rendering work
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    extras = catalogue_extras(cat_path)
    views = [scenario_view(r, info, cat, extras, fig_dir, out)
             for r, info in ordered(results, cat, qual)]
    with tempfile.TemporaryDirectory(prefix="scmil-report-") as tmp:
        can = can_sections(results, Path(tmp))  # CAN trace / HiL timing (can_trace.py)
    by_stem = {v.res.stem: v for v in views}
    for v in views:
        other = by_stem.get(v.info.compare_with or "")
        if other is not None:
            v.comparison = comparison(v, other, cat)
    judged = {r.id for v in views for r in v.rows}
    uncovered = [req for req in cat.values() if req.id not in judged]
    common, differ = provenance(views)
    commit = _text(_get(views[0].res.run, "git.commit")) if views else NOT_RECORDED
    now = datetime.now(UTC)
    cat_info = {"path": shown_path(cat_path, out), "sha256": sha256_file(cat_path)}
    qual_info = {"path": shown_path(qual.path, out), "sha256": sha256_file(qual.path)}
    doc = {
        "title": qual.document["title"],
        "id": f"{qual.document['id_prefix']}-{commit[:8] if commit != NOT_RECORDED else 'NA'}",
        "revision": revision or str(qual.document["revision"]),
        "date": now.strftime("%Y-%m-%d"),
        "generated": now.strftime("%Y-%m-%d %H:%M:%S UTC"),
        "classification": str(qual.document.get("classification", "")),
        "signatures": qual.signatures,
        "results": rel_link(results_dir, out),
    }
    summary_data = summary(views, uncovered, doc["results"], cat_info, [val, reg])
    # ISO 26262-8 §11, the configuration index and page 1, decided on these results
    parts = qualification_context(qual, results_dir, out, views, results, cat, cat_path,
                                  (val, reg), junit_tests, uncovered, summary_data)
    context = {
        "doc": doc, "qual": qual, "views": views, "status": _overall(views, [val, reg]),
        "tool": tool_identification(views, cat_path, val), "validation": val,
        "regression": reg, "catalogue": cat_info, "qualification_file": qual_info,
        "matrix": requirements_table(views, cat, extras), "uncovered": uncovered,
        "common": common, "differ": differ, "reproduction": _reproduction(results, cat), "can": can,
        "paper_figure": paper_figure(views, fig_dir, out),
        "deviations": deviation_rows(results),
        "regression_figures": regression_figures(results_dir, views, fig_dir, out),
        **parts,
    }
    html = render(context)
    # everything rendered before anything is written; each file atomically (temporary + rename)
    summary_data.update(qualification=parts["chapter"].to_dict(),
                        configuration=parts["config"].to_dict())
    text = json.dumps(summary_data, indent=2, allow_nan=False)
    paths = {"html": out / "report.html"}
    with atomic_path(paths["html"]) as tmp:
        write_html(tmp, html)
    if pdf:
        from reports.pdf import html_to_pdf

        paths["pdf"] = out / "report.pdf"
        with atomic_path(paths["pdf"]) as tmp:
            html_to_pdf(html, tmp, base_url=out)
    paths["junit"] = out / "junit.xml"
    with atomic_path(paths["junit"]) as tmp:
        write_junit(tmp, junit_suites(views, uncovered, cat_info["sha256"], (val, reg), out))
    paths["summary"] = out / "summary.json"
    atomic_write_text(paths["summary"], text)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil report", description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path,
                    help="results folder written by 'scmil run' or 'scmil sweep'")
    ap.add_argument("--out", type=Path, help="where to write the report (default: RESULTS)")
    ap.add_argument("--catalogue", type=Path, help="requirements catalogue (default: shipped)")
    ap.add_argument("--pdf", action="store_true", help="also write report.pdf (WeasyPrint)")
    ap.add_argument("--validation", type=Path,
                    help="scmil validate output folder (default: RESULTS/validation if there)")
    ap.add_argument("--regress", type=Path, dest="regression",
                    help="scmil regress --junit file (default: RESULTS/regress.xml if there)")
    ap.add_argument("--tests", type=Path, metavar="JUNIT",
                    help="pytest JUnit of the abnormal-operation suites (tests/bad_inputs, "
                         "tests/test_foreign_fmus.py, tests/test_interrupt.py) to embed in the "
                         "tool-qualification chapter (default: RESULTS/tests.xml if there)")
    ap.add_argument("--qualification", type=Path,
                    help="tool-qualification data (default: docs/qualification.toml)")
    ap.add_argument("--revision", help="document revision (default: from the qualification "
                                       "data)")
    ap.add_argument("--strict", action="store_true",
                    help="exit 1 when any requirement fails (default: 0 once written)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.out is not None:
        prepare_out_dir(args.out)  # before any work
    if is_sweep(args.results):
        return _sweep_main(args)
    paths = write_report(args.results, args.out, catalogue_path=args.catalogue,
                         validation=args.validation, regression=args.regression,
                         qualification=args.qualification, revision=args.revision, pdf=args.pdf,
                         tests=args.tests)
    data = json.loads(paths["summary"].read_text(encoding="utf-8"))
    from reports.judge import status_word

    for stem, sc in data["scenarios"].items():
        vs = sc["verdicts"]
        by = {s: [v["id"] for v in vs if v.get("status") == s]
              for s in ("fail", "not_evaluable", "deviation")}
        ok = sum(v.get("status") == "pass" for v in vs)
        extra = [f"{k.replace('_', ' ')}: {', '.join(ids)}" for k, ids in
                 (("failed", by["fail"]), ("not evaluable", by["not_evaluable"]),
                  ("accepted deviations", [f"{v['id']} ({v['deviation']})" for v in vs
                                           if v.get("status") == "deviation"])) if ids]
        print(f"{status_word(sc['status'])} {stem}: {ok}/{len(vs)} requirements met"
              + (f" ({'; '.join(extra)})" if extra else "")
              + (f"; NOT A PASS: {sc['run_error']}" if sc["run_error"] else ""))
    if data["not_covered"]:
        print(f"not covered by these results: {', '.join(data['not_covered'])}")
    for kind, ev in data["evidence"].items():
        print(f"{kind}: {ev['status']}" + (f" ({ev['note']})" if ev["note"] else ""))
    for kind, label in (("html", "report"), ("pdf", "pdf"), ("junit", "junit"),
                        ("summary", "json")):
        if kind in paths:
            print(f"{label + ':':<7} {paths[kind]}")
    print(f"report written in {time.perf_counter() - t0:.2f} s")
    return 1 if args.strict and not data["passed"] else 0


def _sweep_main(args: argparse.Namespace) -> int:
    """The report of a sweep folder (:mod:`reports.sweep_report`)."""
    from reports.sweep_report import write_sweep_report

    paths = write_sweep_report(args.results, args.out, load_catalogue(args.catalogue))
    data = json.loads(paths["summary"].read_text(encoding="utf-8"))
    for stem, sc in data["scenarios"].items():
        st = ", ".join(f"{v} {k}" for k, v in sc["statuses"].items() if v)
        print(f"{stem}: {sc['runs']} runs ({st})")
        for rid, r in sc["requirements"].items():
            lo, hi = r["ci95"]
            mark = "ok  " if r["passed_threshold"] else "FAIL"
            print(f"  {mark} {rid:<18} pass rate {100 * r['rate']:5.1f} % "
                  f"[{100 * lo:.1f}, {100 * hi:.1f}] (threshold {100 * r['threshold']:g} %)")
    print(f"report: {paths['html']}")
    print(f"junit:  {paths['junit']}")
    print(f"json:   {paths['summary']}")
    return 1 if args.strict and not data["passed"] else 0


if __name__ == "__main__":
    sys.exit(main())
