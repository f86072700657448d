"""The parts of the V&V document that are about reading it: the requirements table (each
requirement defined once, verdicts per scenario), provenance as a readable table, page 1's
status lines, the Jinja filters that print human units and short hashes.

:mod:`reports.report` builds the context from these; the template is
``templates/vv_report.html.j2``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jinja2
from markupsafe import Markup, escape

from harness.inputs import sha256_file
from reports.config_index import config_index
from reports.evidence import Evidence, shown_path
from reports.metrics import METRIC_SIGNALS
from reports.qualification_case import (
    PytestEvidence,
    Sources,
    build_chapter,
    controller_result,
    find_result_files,
    paper_result,
)
from reports.requirements import Requirement
from reports.units_fmt import human, human_text

_HEX = re.compile(r"\b([0-9a-f]{12})([0-9a-f]{52})\b")  # SHA-256; git commits stay whole

#: run.json keys the provenance table leaves to the tool identification and the configuration
#: index (git, FMUs, versions, platform) or that are per-run by nature (name, description)
PROVENANCE_ELSEWHERE = ("git.", "fmus.", "versions.", "platform.", "scenario.name",
                        "scenario.description")


def short_hashes(value: Any) -> Markup:
    """Every SHA-256 in ``value`` as its first 12 hex digits, the whole hash in the
    HTML title (tooltip); the rest escaped as usual."""
    text = str(value)
    out, last = [], 0
    for m in _HEX.finditer(text):
        out.append(escape(text[last:m.start()]))
        out.append(Markup('<span class="hash" title="{}">{}</span>').format(m.group(0),
                                                                            m.group(1)))
        last = m.end()
    out.append(escape(text[last:]))
    return Markup("").join(out)


def human_filter(value: Any) -> str:
    return human_text(value) if isinstance(value, str) else str(value)


def environment(base: jinja2.Environment) -> jinja2.Environment:
    """``base`` with the document's filters (an overlay: ``base`` itself is not changed)."""
    env = base.overlay()
    env.filters.update(human=human_filter, hashes=short_hashes)
    return env


# --- requirements, each once -----------------------------------------------------------------


def requirements_table(views: Sequence[Any], catalogue: Mapping[str, Requirement],
                       extras: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """Each catalogue requirement once; requirements with the same text, metric and limit
    (the MPC feasibility and solve time of every scenario) share a row, with their verdict in
    each scenario that judges one of them."""
    by = {(v.anchor, r.id): r for v in views for r in v.rows}
    cols = [(v.anchor, v.info.label) for v in views if any(r.id != "RUN" for r in v.rows)]
    groups: dict[tuple[str, str, str], list[Requirement]] = {}
    for req in catalogue.values():
        groups.setdefault((req.text, req.metric, req.limit_text()), []).append(req)
    rows = []
    for reqs in groups.values():
        req = reqs[0]
        verdicts = []  # (scenario label, trace row) where the scenario judges one of reqs
        for anchor, label in cols:
            hit = next((by[anchor, r.id] for r in reqs if (anchor, r.id) in by), None)
            if hit is not None:
                verdicts.append((label, hit))
        extra = extras.get(req.id, {})
        rows.append({"ids": [r.id for r in reqs], "text": req.text, "source": req.source,
                     "rationale": str(extra.get("rationale", "") or ""), "metric": req.metric,
                     "stl": str(getattr(req, "stl", "") or extra.get("stl", "") or ""),
                     "signals": ", ".join(METRIC_SIGNALS.get(req.metric, ())),
                     "limit": req.limit_text(), "kind": str(getattr(req, "kind", "") or ""),
                     "verdicts": verdicts, "covered": bool(verdicts)})
    return {"cols": cols, "rows": rows,
            "junit": "testcase classname scmil.<results folder>, name <ID>"}


# --- provenance --------------------------------------------------------------------------------

_LABELS = {"scenario": "scenario", "parameters": "FMU parameter", "driver": "driver",
           "judging": "judging", "rates": "rate"}


def value_text(key: str, value: Any) -> str:
    """A run.json value as a reader wants it: yes / no, none, times with their unit (ms below
    0.1 s), at most 4 significant digits."""
    if isinstance(value, bool):
        return "yes" if value else "no"
    if value is None or value == "":
        return "—"
    if isinstance(value, Mapping | list | tuple):
        return ", ".join(value_text(key, v) for v in value) if value and not isinstance(
            value, Mapping) else "none"
    if isinstance(value, int | float):
        unit = "s" if _SECONDS_KEY.search(key) else ""
        return human(float(value), unit) if math.isfinite(float(value)) else str(value)
    return str(value)


#: run.json keys holding seconds (wall_time_s, base_step, duration, rates.*, release_time ...)
_SECONDS_KEY = re.compile(r"(_s|_time|step|duration|_hold|rates\.\w+)$")


def _leaves(data: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """Nested JSON as (dotted key, raw value) pairs; an empty table is one leaf."""
    if isinstance(data, Mapping) and data:
        out: list[tuple[str, Any]] = []
        for k, v in data.items():
            out += _leaves(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return [(prefix, data)]


def provenance_rows(runs: Sequence[Mapping[str, Any]]
                    ) -> tuple[list[tuple[str, str]], list[tuple[str, list[str]]]]:
    """(key, value) shared by every run, then (key, value per run) for keys that differ;
    keys that other tables show (git, FMUs, versions, platform) left out."""
    flat: list[dict[str, Any]] = []
    for run in runs:
        flat.append({k: v for k, v in _leaves(run) if not k.startswith(PROVENANCE_ELSEWHERE)})
    keys: list[str] = []
    for f in flat:
        keys += [k for k in f if k not in keys]
    common, differ = [], []
    for k in keys:
        vals = [value_text(k, f[k]) if k in f else "—" for f in flat]
        if all(v == vals[0] for v in vals):
            common.append((k, vals[0]))
        else:
            differ.append((k, vals))
    return common, differ


# --- page 1 -------------------------------------------------------------------------------------


def tool_rows(runs: Sequence[Mapping[str, Any]], catalogue_sha: str, catalogue_name: str,
              validation_commit: str | None) -> list[tuple[str, str]]:
    """Tool, version, commit, dirty flag, FMUs (SHA-256): short, for page 1; a value that
    differs between the runs says so."""
    def one(*path: str) -> str:
        vals = set()
        for run in runs:
            node: Any = run
            for key in path:
                node = node.get(key) if isinstance(node, Mapping) else None
            vals.add(value_text(".".join(path), node) if node is not None else "not recorded")
        return vals.pop() if len(vals) == 1 else "differs per scenario (see Provenance)"

    version = one("versions", "scmil")
    rows = [("tool", "scmil" + (f" {version}" if version != "not recorded" else
                                 " (version not recorded)")),
            ("git commit", one("git", "commit")),
            ("git dirty (uncommitted changes)", one("git", "dirty"))]
    if validation_commit:
        rows.append(("git commit of the validation run", validation_commit))
    names: list[str] = []
    for run in runs:
        names += [n for n in (run.get("fmus") or {}) if n not in names]
    rows += [(f"{n}.fmu SHA-256, GUID", f"{one('fmus', n, 'sha256')}, {one('fmus', n, 'guid')}")
             for n in names]
    rows += [("Python, platform", f"{one('platform', 'python')}, {one('platform', 'system')}"),
             ("C compiler", one("versions", "compiler")),
             (f"requirements catalogue ({catalogue_name})", catalogue_sha)]
    return rows


def overall_reasons(summary: Mapping[str, Any]) -> list[str]:
    """Why the document's verdict is what it is (the summary's reasons, else derived)."""
    reasons = summary.get("reasons")
    if isinstance(reasons, list):
        return [str(r) for r in reasons]
    out = []
    for sc in summary.get("scenarios", {}).values():
        out += [f"{sc.get('label')} {r['id']}: FAIL" for r in sc.get("trace", [])
                if r.get("status") == "fail"]
    return out



def paper_counts(results: Sequence[Any], catalogue: Mapping[str, Requirement]
                 ) -> dict[str, int] | None:
    """Claims of the paper by result (the reproduction table's own counts), for page 1."""
    from reports import reproduction

    counts = getattr(reproduction, "counts", None)
    if counts is None:  # a reproduction table without claim counts
        return None
    return counts(reproduction.rows(catalogue, {r.stem: r.verdicts for r in results},
                                    {r.stem: r.metrics for r in results}))


def qualification_context(qual: Any, results_dir: Path, out: Path, views: Sequence[Any],
                          results: Sequence[Any], catalogue: Mapping[str, Requirement],
                          catalogue_path: Path, evidence: tuple[Evidence, Evidence],
                          tests: PytestEvidence | None, uncovered: Sequence[Requirement],
                          summary: Mapping[str, Any]) -> dict[str, Any]:
    """The template context of the §11 chapter, the configuration index and page 1:
    ``chapter``, ``config``, ``front``, ``anomalies_file``."""
    val, reg = evidence
    runs = {v.info.label: v.res.run for v in views}
    inputs: dict[str, Path | None] = {"requirements catalogue": catalogue_path,
                                      "qualification data": qual.path}
    if qual.anomalies_path is not None:
        inputs["known anomalies"] = qual.anomalies_path
    if tests is not None:
        inputs["abnormal-operation tests (JUnit)"] = out / tests.link
    config = config_index(results_dir, out, runs, inputs)
    statuses = {v.info.label: v.status for v in views}
    chapter = build_chapter(qual, Sources(
        validation=val, regression=reg, tests=tests,
        rows={v.info.label: v.rows for v in views}, runs=runs, statuses=statuses,
        config=config, result_files=find_result_files(results_dir, out, runs, statuses)))
    front = {"controller": controller_result(summary, [(r.id, r.scenario) for r in uncovered]),
             "paper": paper_result(paper_counts(results, catalogue)),
             "reasons": overall_reasons(summary)}
    anomalies = qual.anomalies_path
    return {"chapter": chapter, "config": config, "front": front,
            "anomalies_file": {"path": shown_path(anomalies, out), "sha256": sha256_file(anomalies)}
            if anomalies is not None and anomalies.is_file() else None}
