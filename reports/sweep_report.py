"""The report of a sweep folder (``scmil report DIR`` when DIR holds a ``sweep.json``).

Per scenario of the sweep: the pass rate of every requirement with its 95 % Wilson interval
(a JUnit case per requirement passes when the rate reaches the sweep's ``pass_threshold``), a
figure per requirement (histogram of its metric with the limit, then the metric against each
varied quantity, failed runs in red), for sweeps with two or more grid quantities the pass/fail
map over the first two with the boundary (contour at a pass fraction of 0.5), the sensitivity
ranking of the varied quantities per metric (Spearman's rho; Sobol' first-order and total
indices with SALib for a ``saltelli`` design), the worst runs per requirement with the command
that re-runs each as a plain scenario, and the runs that aborted or crashed with their errors.
Writes ``report.html``, ``junit.xml`` and ``summary.json``; it reads the store only.
"""

from __future__ import annotations

import json
import math
import tempfile
import warnings
from collections.abc import Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from reports.html import Image, Row, Section, render_html, write_html
from reports.junit import Case, Suite, write_junit
from reports.requirements import Requirement, load_catalogue
from reports.sweep_results import SweepResults, load_sweep_results

WORST = 3
Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (E. B. Wilson, JASA 1927)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def _col(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if r.get(key) is None else float(r[key]) for r in rows], dtype=float)


def _fmt(v: float | None) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _requirements(rows: list[dict[str, Any]], cat: Mapping[str, Requirement]) -> list[Requirement]:
    # the store has a column per requirement of any scenario: a scenario's are those judged
    # (not null) in at least one of its runs
    ids = sorted({k[8:] for r in rows for k, v in r.items()
                  if k.startswith("verdict.") and v is not None})
    return [cat[i] for i in ids if i in cat]


def pass_rates(rows: list[dict[str, Any]], reqs: list[Requirement]) -> dict[str, dict[str, Any]]:
    """Per requirement: runs n, passed k, rate, Wilson 95 % interval. A run that aborted or
    crashed counts as not passing every requirement of its scenario."""
    out = {}
    n = len(rows)
    for req in reqs:
        k = sum(1 for r in rows if r.get(f"verdict.{req.id}") is True)
        lo, hi = wilson(k, n)
        out[req.id] = {"n": n, "passed": k, "rate": k / n if n else math.nan,
                       "ci95": [lo, hi]}
    return out


def spearman(rows: list[dict[str, Any]], params: list[str], metric: str
             ) -> list[tuple[str, float, float]]:
    """(param, rho, p) sorted by |rho|; NaN where the metric or the param does not vary."""
    from scipy.stats import spearmanr

    y = _col(rows, f"metric.{metric}")
    out = []
    for p in params:
        x = _col(rows, f"param.{p}")
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
            out.append((p, math.nan, math.nan))
            continue
        res = spearmanr(x[ok], y[ok])
        out.append((p, float(res.statistic), float(res.pvalue)))
    return sorted(out, key=lambda t: -abs(t[1]) if math.isfinite(t[1]) else 1.0)


def sobol_indices(rows: list[dict[str, Any]], params: list[str], metric: str, seed: int
                  ) -> dict[str, dict[str, float]] | None:
    """Sobol' S1 / ST (SALib) of a Saltelli design, or None when runs are missing/non-finite.
    The design's points are in the unit cube and each quantity a monotone map of its own
    coordinate, so the indices of the coordinates are those of the quantities."""
    from SALib.analyze import sobol

    d = len(params)
    y = _col(rows, f"metric.{metric}")
    if d == 0 or len(y) % (d + 2) or not np.all(np.isfinite(y)) or np.ptp(y) == 0:
        return None
    problem = {"num_vars": d, "names": params, "bounds": [[0.0, 1.0]] * d}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = sobol.analyze(problem, y, calc_second_order=False, seed=seed)
    return {p: {"S1": float(res["S1"][i]), "S1_conf": float(res["S1_conf"][i]),
                "ST": float(res["ST"][i]), "ST_conf": float(res["ST_conf"][i])}
            for i, p in enumerate(params)}


def _limit_lines(ax: Any, req: Requirement, vertical: bool) -> None:
    limits = req.limit if isinstance(req.limit, tuple) else (req.limit,)
    for lim in limits:
        (ax.axvline if vertical else ax.axhline)(float(lim), color="k", ls="--", lw=1)


def requirement_figure(rows: list[dict[str, Any]], req: Requirement, params: list[str],
                       path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    y = _col(rows, f"metric.{req.metric}")
    ok = np.array([r.get(f"verdict.{req.id}") is True for r in rows])
    n = 1 + len(params)
    fig, axes = plt.subplots(1, n, figsize=(3.1 * n, 2.6), squeeze=False)
    ax = axes[0][0]
    fin = np.isfinite(y)
    if fin.any():
        ax.hist(y[fin], bins=min(30, max(5, int(np.sqrt(fin.sum())) + 1)), color="#4c72b0")
    _limit_lines(ax, req, vertical=True)
    ax.set_xlabel(f"{req.metric} [{req.unit}]" if req.unit else req.metric, fontsize=8)
    ax.set_ylabel("runs", fontsize=8)
    ax.set_title(f"{req.id} (limit {req.limit_text()})", fontsize=8)
    for i, p in enumerate(params, start=1):
        ax = axes[0][i]
        x = _col(rows, f"param.{p}")
        ax.scatter(x[ok & fin], y[ok & fin], s=8, c="#1a7f37", label="pass")
        ax.scatter(x[~ok & fin], y[~ok & fin], s=10, c="#cf222e", marker="x", label="fail")
        _limit_lines(ax, req, vertical=False)
        ax.set_xlabel(p, fontsize=8)
        if i == 1:
            ax.set_ylabel(req.metric, fontsize=8)
    for a in axes[0]:
        a.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def grid_map(rows: list[dict[str, Any]], grid: list[dict[str, Any]], path: Path,
             ids: list[str] | None = None) -> Path | None:
    """Pass fraction over the first two grid quantities (other quantities pooled), with the
    0.5 contour as the boundary. A run passes when it meets every requirement of ``ids``
    (default: its status is passed)."""
    if len(grid) < 2 or len(grid[0]["values"]) < 2 or len(grid[1]["values"]) < 2:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    gx, gy = grid[0], grid[1]
    xs, ys = np.array(gx["values"], float), np.array(gy["values"], float)
    frac = np.full((len(ys), len(xs)), np.nan)
    px, py = _col(rows, f"param.{gx['name']}"), _col(rows, f"param.{gy['name']}")
    passed = np.array([all(r.get(f"verdict.{i}") is True for i in ids) if ids
                       else r["status"] == "passed" for r in rows])
    for i, yv in enumerate(ys):
        for j, xv in enumerate(xs):
            m = np.isclose(px, xv) & np.isclose(py, yv)
            if m.any():
                frac[i, j] = passed[m].mean()
    fig, ax = plt.subplots(figsize=(5.2, 4.0))
    mesh = ax.pcolormesh(xs, ys, frac, cmap="RdYlGn", vmin=0, vmax=1, shading="nearest")
    what = ", ".join(ids) if ids else "every requirement"
    fig.colorbar(mesh, ax=ax, label=f"fraction of runs meeting {what}")
    if np.nanmin(frac) < 0.5 < np.nanmax(frac):
        ax.contour(xs, ys, np.nan_to_num(frac, nan=0.0), levels=[0.5], colors="k",
                   linewidths=2)
    ax.set_xlabel(gx["name"])
    ax.set_ylabel(gy["name"])
    ax.set_title("pass/fail map (black: boundary, pass fraction 0.5)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _worst(rows: list[dict[str, Any]], req: Requirement, k: int = WORST) -> list[dict]:
    key = f"margin.{req.id}"
    scored = [(r.get(key) if r.get(key) is not None else -math.inf, r) for r in rows]
    scored.sort(key=lambda t: (t[0], t[1]["index"]))
    return [r for _, r in scored[:k]]


def scenario_section(res: SweepResults, stem: str, rows: list[dict[str, Any]],
                     cat: Mapping[str, Requirement], workdir: Path) -> tuple[Section, dict]:
    man = res.manifest
    threshold = float(man.get("pass_threshold", 1.0))
    params = [p["name"] for p in res.params]
    reqs = _requirements(rows, cat)
    rates = pass_rates(rows, reqs)
    statuses = {s: sum(r["status"] == s for r in rows) for s in
                ("passed", "failed", "aborted", "crashed")}
    table = []
    for req in reqs:
        pr = rates[req.id]
        lo, hi = pr["ci95"]
        thr = float(man.get("thresholds", {}).get(req.id, threshold))
        ok = pr["rate"] >= thr
        pr["threshold"], pr["passed_threshold"] = thr, ok
        table.append(Row(id=req.id, text=req.text,
                         measured=f"{pr['passed']}/{pr['n']} = {100 * pr['rate']:.1f} % "
                                  f"[{100 * lo:.1f}, {100 * hi:.1f}]",
                         limit=f"≥ {100 * thr:g} % (metric {req.limit_text()})",
                         status="pass" if ok else "fail",
                         evidence=f"metric {req.metric}; 95 % Wilson interval in brackets"))
    bad = statuses["aborted"] + statuses["crashed"]
    if bad:
        table.insert(0, Row(id="RUNS", text="Every run ran to its end", measured=f"{bad} not",
                            limit="0", status="fail",
                            reason=f"{statuses['aborted']} aborted, {statuses['crashed']} "
                                   "crashed (see below)"))
    images = []
    for req in reqs:
        fig = requirement_figure(rows, req, params, workdir / f"{stem}_{req.id}.png")
        images.append(Image.from_png(fig, f"{req.id}: {req.metric} over the runs (limit dashed)"
                                          " and against each varied quantity"))
    grid = [p for p in res.params if p.get("values") is not None]
    map_ids = [i for i in man.get("map", []) if any(r.id == i for r in reqs)]
    gm = grid_map(rows, grid, workdir / f"{stem}_map.png", map_ids)
    if gm is not None:
        images.insert(0, Image.from_png(gm, f"{stem}: pass/fail map over {grid[0]['name']} x "
                                            f"{grid[1]['name']}"))
    trace: list[tuple[str, list[tuple[str, str]]]] = []
    sens: dict[str, Any] = {}
    for metric in dict.fromkeys(r.metric for r in reqs):
        ranking = spearman(rows, params, metric)
        sens[metric] = {"spearman": {p: {"rho": rho, "p": pv} for p, rho, pv in ranking}}
        items = [(p, f"rho = {_fmt(rho)} (p = {_fmt(pv)})") for p, rho, pv in ranking]
        if man.get("design") == "saltelli":
            si = sobol_indices(rows, params, metric, int(man.get("seed", 0)))
            sens[metric]["sobol"] = si
            if si is None:
                items.append(("Sobol' indices", "not available (runs missing or non-finite)"))
            else:
                items += [(f"{p} Sobol'", f"S1 = {v['S1']:.3f} ± {v['S1_conf']:.3f}, "
                                          f"ST = {v['ST']:.3f} ± {v['ST_conf']:.3f}")
                          for p, v in sorted(si.items(), key=lambda t: -t[1]["ST"])]
        trace.append((f"Sensitivity of {metric} (Spearman rank correlation, strongest first)",
                      items))
    worst_doc = {}
    for req in reqs:
        items = []
        worst_doc[req.id] = []
        for r in _worst(rows, req):
            values = ", ".join(f"{p} = {_fmt(r.get(f'param.{p}'))}" for p in params)
            cmd = f"scmil run {res.folder / 'scenarios' / (r['run_id'] + '.toml')} --out rerun"
            kept = "series kept" if r["run_id"] in res.series else "no series kept"
            items.append((f"run {r['index']} ({r['run_id']}) {r['status']}",
                          f"{req.metric} = {_fmt(r.get(f'metric.{req.metric}'))}; {values}; "
                          f"{kept}; re-run: {cmd}"))
            worst_doc[req.id].append({"run_id": r["run_id"], "index": r["index"],
                                      "command": cmd})
        trace.append((f"Worst runs for {req.id} (smallest margin to the limit)", items))
    errs = [r for r in rows if r["status"] in ("aborted", "crashed")]
    if errs:
        trace.append(("Runs that aborted or crashed", [
            (f"run {r['index']} ({r['run_id']}) {r['status']}", str(r.get("error")))
            for r in errs[:50]]))
    notes = []
    expected = int(man.get("runs", 0)) // max(len(man.get("scenarios", [])), 1)
    if expected and len(rows) < expected:
        notes.append(f"incomplete sweep: {len(rows)} of {expected} runs recorded; run the same "
                     "'scmil sweep' command again to finish it")
    desc = (f"{len(rows)} runs: " + ", ".join(f"{v} {k}" for k, v in statuses.items())
            + f"; a requirement passes when its pass rate reaches its threshold (default "
              f"{100 * threshold:g} %)")
    section = Section(anchor=stem, title=f"Scenario {stem}", rows=table, images=images,
                      trace=trace, notes=notes, description=desc)
    doc = {"runs": len(rows), "statuses": statuses, "requirements": rates,
           "sensitivity": sens, "worst": worst_doc}
    return section, doc


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _nan_to_none(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_nan_to_none(v) for v in x]
    return x


def write_sweep_report(folder: str | Path, out_dir: str | Path | None = None,
                       catalogue: Mapping[str, Requirement] | None = None) -> dict[str, Path]:
    res = load_sweep_results(folder)
    out = Path(out_dir) if out_dir is not None else res.folder
    cat = load_catalogue() if catalogue is None else catalogue
    stems = list(dict.fromkeys([*res.manifest.get("scenarios", []),
                                *(r["scenario"] for r in res.rows)]))
    sections, docs = [], {}
    with tempfile.TemporaryDirectory(prefix="scmil-sweep-report-") as tmp:
        for stem in stems:
            rows = [r for r in res.rows if r["scenario"] == stem]
            if rows:
                section, docs[stem] = scenario_section(res, stem, rows, cat, Path(tmp))
                sections.append(section)
    man = res.manifest
    params = "; ".join(
        f"{p['name']}: " + (f"{len(p['values'])} values {min(p['values']):g}..{max(p['values']):g}"
                            if p.get("values") is not None else
                            f"{p['distribution']} {p['args']}") for p in res.params)
    html = render_html(f"scmil sweep report: {man.get('name')}", sections,
                       subtitle=f"{res.folder} · "
                                + (f"design {man.get('design')}, seed {man.get('seed')} · "
                                   if any(p.get("values") is None for p in res.params) else
                                   "full grid · ") + params,
                       words=("scenario", "requirement"))
    suites = []
    for stem, sec in zip([s for s in stems if s in docs], sections, strict=True):
        cases = [Case(name=f"{r.id}: {r.text}", classname=f"scmil.sweep.{stem}",
                      status="error" if r.id == "RUNS" else r.status,
                      message=f"pass rate {r.measured}, required {r.limit}"
                      if r.id != "RUNS" else r.reason) for r in sec.rows]
        suites.append(Suite(name=f"{man.get('name')}.{stem}", cases=cases,
                            properties={"sweep": str(man.get("name")),
                                        "design": str(man.get("design")),
                                        "seed": str(man.get("seed")),
                                        "runs": str(docs[stem]["runs"])}))
    out.mkdir(parents=True, exist_ok=True)
    paths = {"html": write_html(out / "report.html", html),
             "junit": write_junit(out / "junit.xml", suites, name="scmil-sweep"),
             "summary": out / "summary.json"}
    summary = {"sweep": man.get("name"), "folder": str(res.folder),
               "generated": datetime.now(UTC).isoformat(timespec="seconds"),
               "design": man.get("design"), "seed": man.get("seed"),
               "pass_threshold": man.get("pass_threshold"),
               "passed": all(s.status == "pass" for s in sections),
               "scenarios": docs}
    paths["summary"].write_text(json.dumps(_nan_to_none(summary), indent=2, allow_nan=False)
                                + "\n", encoding="utf-8")
    return paths
