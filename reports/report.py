"""``scmil report RESULTS_DIR [--out DIR]``: the V&V report of a results folder.

Writes ``report.html`` (self-contained: verdict tables first, then the Figure-4 and bird's-eye
plots, then traceability), ``junit.xml`` (one test case per requirement) and ``summary.json``
(metrics and verdicts of every scenario) into ``--out`` (default: the results folder), and prints
where they are. It reads results only; it never runs a simulation.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import tempfile
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from harness.outputs import atomic_path, atomic_write_text, prepare_out_dir
from reports import reproduction
from reports.can_trace import can_sections
from reports.figures import LANE_WIDTH, plot_birds_eye, plot_figure4
from reports.html import Image, Row, Section, flatten, render_html, write_html
from reports.junit import Case, Suite, write_junit
from reports.requirements import Requirement, load_catalogue
from reports.results import ScenarioResult, load_results
from reports.sweep_results import is_sweep

NOT_RECORDED = "not recorded"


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
    if isinstance(value, Mapping):
        return ", ".join(f"{k}: {_text(v)}" for k, v in value.items()) or NOT_RECORDED
    return str(value)


def _fmu_rows(fmus: Any) -> list[tuple[str, str]]:
    if isinstance(fmus, Mapping):
        items = [(str(k), v) for k, v in fmus.items()]
    elif isinstance(fmus, list):
        items = [(str(v.get("name", i)) if isinstance(v, Mapping) else str(i), v)
                 for i, v in enumerate(fmus)]
    else:
        return [("FMUs", NOT_RECORDED)]
    rows = []
    for name, info in items:
        info = info if isinstance(info, Mapping) else {"path": info}
        for key in ("path", "sha256", "guid"):
            rows.append((f"{name} {key}", _text(info.get(key))))
        for key, value in info.items():
            if key not in ("path", "sha256", "guid", "name"):
                rows.append((f"{name} {key}", _text(value)))
    return rows or [("FMUs", NOT_RECORDED)]


def traceability(run: Mapping[str, Any]) -> list[tuple[str, list[tuple[str, str]]]]:
    """The traceability block from a run.json: provenance, FMUs, versions, parameters, rest."""
    dirty = _get(run, "git.dirty", "git_dirty")
    provenance = [
        ("git commit", _text(_get(run, "git.commit", "git_commit", "commit"))),
        ("git dirty (uncommitted changes)", _text(dirty)),
        ("date", _text(_get(run, "date", "started", "timestamp"))),
        ("platform", _text(_get(run, "platform", "environment.platform"))),
        ("scenario file", _text(_get(run, "scenario.path", "scenario_path", "scenario_file"))),
        ("scenario SHA-256", _text(_get(run, "scenario.sha256", "scenario_sha256"))),
    ]
    groups = [("Provenance", provenance), ("FMUs (path, SHA-256, GUID)",
                                           _fmu_rows(_get(run, "fmus")))]
    versions = _get(run, "versions")
    rows = flatten(versions) if isinstance(versions, Mapping) and versions else [
        ("versions", NOT_RECORDED)]
    if not any(k.split(".")[-1] in ("compiler", "cc", "gcc", "clang") for k, _ in rows):
        rows.append(("C compiler", _text(_get(run, "compiler", "environment.compiler"))))
    groups.append(("Package and compiler versions", rows))
    params = _get(run, "parameters")
    groups.append(("Parameters", flatten(params) if params else [("parameters", NOT_RECORDED)]))
    warnings = run.get("warnings")
    if warnings:  # imperfections the run coped with (FMU diagnostics, fast path off, ...)
        groups.append(("Warnings", [(f"warning {i}", _text(w))
                                    for i, w in enumerate(warnings, 1)]))
    shown = {"git", "git_commit", "git_dirty", "commit", "date", "platform", "scenario",
             "scenario_path", "scenario_sha256", "scenario_file", "fmus", "versions",
             "parameters", "compiler", "warnings",
             "hil"}  # hil: the CAN trace section shows it
    rest = {k: v for k, v in run.items() if k not in shown}
    if rest:
        groups.append(("Other run metadata", flatten(rest)))
    return groups


RUN_ID = "RUN"
RUN_TEXT = "The simulation ran to its end (no unit failed)"


def _lane_width(run: Mapping[str, Any]) -> float:
    """The road's lane width from run.json (scenario or parameters), else the default."""
    for key, value in flatten({"scenario": run.get("scenario") or {},
                               "parameters": run.get("parameters") or {}}):
        if key.split(".")[-1] == "lane_width":
            try:
                v = float(value)
            except (TypeError, ValueError):
                break
            if math.isfinite(v) and 1.0 <= v <= 10.0:  # a plausible lane, else the default
                return v
            break
    return LANE_WIDTH


def scenario_section(res: ScenarioResult, workdir: Path) -> Section:
    lane = _lane_width(res.run)
    fig4 = plot_figure4(res.timeseries, workdir / f"{res.stem}_fig4.png", title=res.stem,
                        lane_width=lane)
    bird = plot_birds_eye(res.timeseries, workdir / f"{res.stem}_bird.png", lane_width=lane)
    rows = [Row.from_verdict(v) for v in res.verdicts]
    for r in rows:
        r.evidence += f" from {res.stem}/timeseries.csv"
    if res.run_error:
        rows.insert(0, Row(id=RUN_ID, text=RUN_TEXT, measured="aborted", limit="completed",
                           status="fail", reason=res.run_error,
                           evidence=f"completed/error in {res.stem}/run.json"))
    return Section(
        anchor=res.stem, title=f"Scenario {res.stem}", rows=rows, notes=res.notes,
        images=[Image.from_png(fig4, "Figure-4 layout: torques, LoHA/LoSA, lateral error, "
                               "lateral acceleration, TTC with the left-lane vehicle"),
                Image.from_png(bird, "Bird's-eye view: lanes, ego path (colour: LoSA), "
                               "traffic")],
        trace=traceability(res.run),
        description=f"results: {res.folder}",
    )


def uncovered_section(results: list[ScenarioResult], catalogue: Mapping[str, Requirement]
                      ) -> Section | None:
    judged = {v.id for r in results for v in r.verdicts}
    rows = [Row(id=req.id, text=req.text, measured="—", limit=req.limit_text(), status="n/a",
                reason=f"scenario {req.scenario!r} is not in these results")
            for req in catalogue.values() if req.id not in judged]
    if not rows:
        return None
    return Section(anchor="not-covered", title="Catalogue requirements not covered", rows=rows,
                   description="Requirements of the catalogue whose scenario was not run here.")


def junit_suites(results: list[ScenarioResult], uncovered: Section | None) -> list[Suite]:
    suites = []
    for res in results:
        cases = []
        for v in res.verdicts:
            msg = v.reason or f"measured {v.measured_text()}, required {v.limit_text()}"
            details = (f"requirement {v.id}: {v.text}\nmetric {v.metric}: measured "
                       f"{v.measured_text()}, required {v.limit_text()}")
            if v.reason and not v.reason.startswith("measured"):
                details += f"\n{v.reason}"
            cases.append(Case(name=f"{v.id}: {v.text}", classname=f"scmil.{res.stem}",
                              status="pass" if v.passed else "fail", message=msg,
                              details=details))
        if res.run_error:
            cases.insert(0, Case(name=f"{RUN_ID}: {RUN_TEXT}", classname=f"scmil.{res.stem}",
                                 status="error", message=res.run_error))
        props = {re.sub(r"\W+", "_", k.split(" (")[0]).strip("_").lower(): v
                 for k, v in traceability(res.run)[0][1]}
        suites.append(Suite(name=res.stem, cases=cases, properties=props))
    if uncovered:
        suites.append(Suite(name="not-covered", cases=[
            Case(name=f"{r.id}: {r.text}", classname="scmil.not-covered", status="n/a",
                 message=r.reason) for r in uncovered.rows]))
    return suites


def summary(results: list[ScenarioResult], uncovered: Section | None, results_dir: Path
            ) -> dict[str, Any]:
    return {
        "results": str(results_dir),
        "generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "passed": all(r.passed for r in results),
        "scenarios": {r.stem: {"passed": r.passed, "run_error": r.run_error,
                               "metrics": {k: (v if math.isfinite(v) else None)
                                           for k, v in r.metrics.items()},
                               "verdicts": [v.to_dict() for v in r.verdicts],
                               "notes": r.notes} for r in results},
        "not_covered": [row.id for row in uncovered.rows] if uncovered else [],
    }


def write_report(results_dir: str | Path, out_dir: str | Path | None = None,
                 catalogue: Mapping[str, Requirement] | None = None) -> dict[str, Path]:
    """Write report.html, junit.xml and summary.json; returns their paths by kind."""
    results_dir = Path(results_dir)
    out = Path(out_dir) if out_dir is not None else results_dir
    cat = load_catalogue() if catalogue is None else catalogue
    results = load_results(results_dir, cat)
    prepare_out_dir(out)  # before the rendering work
    with tempfile.TemporaryDirectory(prefix="scmil-report-") as tmp:
        sections = [scenario_section(r, Path(tmp)) for r in results]
        sections += can_sections(results, Path(tmp))  # CAN trace / HiL timing (can_trace.py)
    uncovered = uncovered_section(results, cat)
    repro = reproduction.html(reproduction.rows(cat, {r.stem: r.metrics for r in results}))
    html = render_html("scmil V&V report", sections, subtitle=f"results {results_dir}",
                       extra=uncovered, words=("scenario", "requirement"), prelude=repro)
    # everything rendered before anything is written; each file atomically (temporary + rename)
    text = json.dumps(summary(results, uncovered, results_dir), indent=2, allow_nan=False)
    paths = {"html": out / "report.html", "junit": out / "junit.xml",
             "summary": out / "summary.json"}
    with atomic_path(paths["html"]) as tmp:
        write_html(tmp, html)
    with atomic_path(paths["junit"]) as tmp:
        write_junit(tmp, junit_suites(results, uncovered))
    atomic_write_text(paths["summary"], text)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil report", description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path,
                    help="results folder written by 'scmil run' or 'scmil sweep'")
    ap.add_argument("--out", type=Path, help="where to write the report (default: RESULTS)")
    ap.add_argument("--catalogue", type=Path, help="requirements catalogue (default: shipped)")
    ap.add_argument("--strict", action="store_true",
                    help="exit 1 when any requirement fails (default: 0 once written)")
    args = ap.parse_args(argv)
    if args.out is not None:
        prepare_out_dir(args.out)  # before any work
    if is_sweep(args.results):
        return _sweep_main(args)
    cat = load_catalogue(args.catalogue)
    paths = write_report(args.results, args.out, cat)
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
    print(f"report: {paths['html']}")
    print(f"junit:  {paths['junit']}")
    print(f"json:   {paths['summary']}")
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
