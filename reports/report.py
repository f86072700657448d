"""``scmil report RESULTS_DIR [--out DIR] [--pdf]``: the V&V report of a results folder.

Writes ``report.html`` (one self-contained document: title page with document id, revision,
tool identification and signature fields; summary verdict; the paper's scenarios S1-S3 first,
then the project's own, each with its verdicts traced to the signal and its plots; the
requirement ↔ test matrix; tool qualification with the embedded validation and regression
evidence; one provenance block), ``report.pdf`` with ``--pdf`` (the same document, print CSS,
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
from reports.evidence import (
    Evidence,
    load_regression,
    load_validation,
    rel_link,
    shown_path,
)
from reports.html import flatten, write_html
from reports.junit import Case, Suite, write_junit
from reports.metrics import MetricTrace, metric_traces
from reports.qualification import Qualification, ScenarioInfo, load_qualification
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
        if any(r.status == "fail" for r in self.rows):
            return "fail"
        return "pass" if self.rows else "n/a"

    @property
    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.rows) for s in ("pass", "fail", "n/a")}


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


#: run.json keys that are per-run by nature (shown in the differences, never "common")
_PROVENANCE_SKIP = ("scenario.name", "scenario.description")


def provenance(views: list[ScenarioView]) -> tuple[list[tuple[str, str]],
                                                  list[tuple[str, list[str]]]]:
    """(rows common to every run, [(key, value per scenario)] for keys that differ)."""
    flat = [dict(flatten(v.res.run)) for v in views]
    keys: list[str] = []
    for f in flat:
        keys += [k for k in f if k not in keys and not k.startswith(_PROVENANCE_SKIP)]
    common, differ = [], []
    for k in keys:
        vals = [f.get(k, "—") for f in flat]
        if all(v == vals[0] for v in vals):
            common.append((k, vals[0]))
        else:
            differ.append((k, vals))
    return common, differ


def tool_identification(views: list[ScenarioView], catalogue_path: Path,
                        validation: Evidence) -> list[tuple[str, str]]:
    """Tool, version, commit, dirty flag, FMUs (GUID, SHA-256), dependencies: from the runs
    (a value that differs between runs says so)."""
    def one(path: str) -> str:
        vals = {_text(_get(v.res.run, path)) for v in views}
        return vals.pop() if len(vals) == 1 else "differs per scenario (see Provenance)"

    rows = [("tool", "scmil"), ("tool version", one("versions.scmil")),
            ("git commit", one("git.commit")),
            ("git dirty (uncommitted changes)", one("git.dirty"))]
    if validation.commit:
        rows.append(("git commit of the validation run", validation.commit))
    fmus: list[str] = []
    for v in views:
        for name in (v.res.run.get("fmus") or {}):
            if name not in fmus:
                fmus.append(name)
    for name in fmus:
        rows += [(f"{name}.fmu GUID", one(f"fmus.{name}.guid")),
                 (f"{name}.fmu SHA-256", one(f"fmus.{name}.sha256"))]
    versions: list[str] = []
    for v in views:
        versions += [k for k in (v.res.run.get("versions") or {}) if k not in versions]
    rows += [(f"{k} version" if k != "compiler" else "C compiler", one(f"versions.{k}"))
             for k in versions if k != "scmil"]
    rows += [("Python", one("platform.python")), ("platform", one("platform.system")),
             ("requirements catalogue", catalogue_path.name),
             ("catalogue SHA-256", sha256_file(catalogue_path))]
    return rows


def _reproduction(results: list[ScenarioResult], catalogue: Mapping[str, Requirement]
                  ) -> str:
    """The "reproduction of the paper" table (reports/reproduction.py) as an HTML fragment;
    empty when no catalogue entry carries a paper value."""
    rows = reproduction.rows(catalogue, {r.stem: r.metrics for r in results})
    return reproduction.html(rows) if rows else ""


# --- JUnit and summary -----------------------------------------------------------------------


def junit_suites(views: list[ScenarioView], uncovered: list[Requirement],
                 catalogue_sha: str) -> list[Suite]:
    suites = []
    for view in views:
        res = view.res
        n = max(len(view.rows), 1)
        wall = float(res.run.get("wall_time_s") or 0.0)
        cases = []
        for r in view.rows:
            status = {"pass": "pass", "fail": "fail", "n/a": "n/a"}[r.status]
            if r.id == RUN_ID:
                status = "error"
            msg = r.reason or f"measured {r.measured}, required {r.limit}"
            out = (f"{r.id}: {r.text}" + (f" (source: {r.source})" if r.source else "")
                   + f"\nscenario {r.scenario} ({res.stem}); metric {r.metric} on {r.signals}, "
                   f"window {r.window}: measured {r.measured} (extreme at {r.t_extreme}), "
                   f"required {r.limit}")
            cases.append(Case(
                name=r.id, classname=f"scmil.{res.stem}", status=status, message=msg,
                details=out + (f"\n{r.reason}" if r.reason else ""), time=wall / n,
                output=out, properties={"text": r.text, "measured": r.measured,
                                        "limit": r.limit, "t_extreme": r.t_extreme,
                                        "signals": r.signals, "window": r.window,
                                        **({"source": r.source} if r.source else {})}))
        props = {"scenario": view.title, "scenario_sha256": _text(_get(res.run,
                                                                       "scenario.sha256")),
                 "git_commit": _text(_get(res.run, "git.commit")),
                 "git_dirty": _text(_get(res.run, "git.dirty")),
                 "catalogue_sha256": catalogue_sha}
        for name, info in (res.run.get("fmus") or {}).items():
            if isinstance(info, Mapping):
                props[f"fmu.{name}.sha256"] = _text(info.get("sha256"))
                props[f"fmu.{name}.guid"] = _text(info.get("guid"))
        suites.append(Suite(name=res.stem, cases=cases, properties=props, time=wall,
                            timestamp=res.run.get("date")))
    if uncovered:
        suites.append(Suite(name="not-covered", cases=[
            Case(name=req.id, classname="scmil.not-covered", status="n/a",
                 message=f"scenario {req.scenario!r} is not in these results",
                 properties={"text": req.text, "limit": req.limit_text()})
            for req in uncovered]))
    return suites


def _overall(views: list[ScenarioView], evidence: list[Evidence]) -> str:
    if any(v.status == "fail" or v.res.run_error for v in views) or any(
            e.status == "fail" for e in evidence):
        return "fail"
    return "pass"


def summary(views: list[ScenarioView], uncovered: list[Requirement], results_rel: str,
            catalogue: dict[str, str], evidence: list[Evidence]) -> dict[str, Any]:
    return {
        "results": results_rel,
        "generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "passed": all(v.res.passed for v in views),
        "catalogue": catalogue,
        "evidence": {e.kind: {"status": e.status, "counts": e.counts,
                              "files": [vars(f) for f in e.files], "note": e.note}
                     for e in evidence},
        "scenarios": {v.res.stem: {
            "label": v.info.label, "passed": v.res.passed, "run_error": v.res.run_error,
            "metrics": {k: (x if math.isfinite(x) else None) for k, x in v.res.metrics.items()},
            "verdicts": [d.to_dict() for d in v.res.verdicts],
            "trace": [r.to_dict() for r in v.rows],
            "notes": v.res.notes} for v in views},
        "not_covered": [r.id for r in uncovered],
    }


# --- the document ----------------------------------------------------------------------------


def _matrix(views: list[ScenarioView], catalogue: Mapping[str, Requirement]
            ) -> dict[str, Any]:
    """Requirement ↔ test: each catalogue requirement, its JUnit test, and its verdict in
    every scenario of these results (— where the scenario does not judge it)."""
    cols = [(v.anchor, v.info.label) for v in views]
    by = {(v.anchor, r.id): r.status for v in views for r in v.rows}
    rows = []
    for req in catalogue.values():
        cells = [by.get((a, req.id), "") for a, _ in cols]
        rows.append({"id": req.id, "text": req.text,
                     "test": f"scmil.{req.scenario}.{req.id}", "cells": cells,
                     "covered": any(cells)})
    return {"cols": cols, "rows": rows}


def render(context: Mapping[str, Any]) -> str:
    from reports.html import ENV

    return ENV.get_template("vv_report.html.j2").render(**context)


def write_report(results_dir: str | Path, out_dir: str | Path | None = None,
                 catalogue: Mapping[str, Requirement] | None = None, *,
                 catalogue_path: str | Path | None = None,
                 validation: str | Path | None = None, regression: str | Path | None = None,
                 qualification: str | Path | None = None, revision: str | None = None,
                 pdf: bool = False) -> dict[str, Path]:
    """Write the report files; returns their paths by kind (html, pdf, junit, summary)."""
    results_dir = Path(results_dir)
    out = Path(out_dir) if out_dir is not None else results_dir
    cat_path = Path(catalogue_path) if catalogue_path is not None else DEFAULT_CATALOGUE
    cat = load_catalogue(cat_path) if catalogue is None else catalogue
    qual = load_qualification(qualification)
    results = load_results(results_dir, cat)
    val = load_validation(validation, results_dir, out)
    reg = load_regression(regression, results_dir, out)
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
    context = {
        "doc": doc, "qual": qual, "views": views, "status": _overall(views, [val, reg]),
        "tool": tool_identification(views, cat_path, val), "validation": val,
        "regression": reg, "catalogue": cat_info, "qualification_file": qual_info,
        "matrix": _matrix(views, cat), "uncovered": uncovered, "common": common,
        "differ": differ, "reproduction": _reproduction(results, cat), "can": can,
    }
    html = render(context)
    # everything rendered before anything is written; each file atomically (temporary + rename)
    text = json.dumps(summary(views, uncovered, doc["results"], cat_info, [val, reg]), indent=2,
                      allow_nan=False)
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
        write_junit(tmp, junit_suites(views, uncovered, cat_info["sha256"]))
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
                         qualification=args.qualification, revision=args.revision, pdf=args.pdf)
    data = json.loads(paths["summary"].read_text(encoding="utf-8"))
    for stem, sc in data["scenarios"].items():
        n = len(sc["verdicts"])
        ok = sum(v["passed"] for v in sc["verdicts"])
        failed = [v["id"] for v in sc["verdicts"] if not v["passed"]]
        print(f"{stem}: {ok}/{n} requirements passed"
              + (f" (failed: {', '.join(failed)})" if failed else "")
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
