"""The "reproduction of the paper" table: one row per claim of the paper, from the verdicts of
the one judge (:mod:`reports.judge`; nothing is judged here).

A claim is the paper's value (``paper``) or words (``paper_note``) of a catalogue requirement;
requirements that repeat one claim in several scenarios (the MPC always feasible and under
1.5 ms in S1, S2 and S3) make one row, whose result is the worst of their verdicts and whose
measured value is the worst one (smallest margin), with its scenario named. Requirements of
kind ``input`` check a scripted input of the scenario, not the loop: their rows say so and do
not count as reproduced. The solve-time row carries the wall-clock maximum beside the judged
thread-CPU maximum, and the processor the runs used.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jinja2

from reports.requirements import Requirement, Verdict, _fmt

#: worst first: the row's result is the first of these that any of its verdicts has
_ORDER = ("fail", "not_evaluable", "deviation", "pass", "n/a")


@dataclass(frozen=True)
class ReproductionRow:
    id: str  # the requirement ids of the claim, "S1-MPC-FEASIBLE, S2-..."
    scenario: str
    quantity: str
    source: str
    paper: str
    band: str
    measured: str
    deviation: str  # "+12.3 %", or "—" when the paper gives no non-zero number
    status: str  # pass | fail | not_evaluable | deviation | n/a
    margin: str = "—"
    status_text: str = ""
    kind: str = "reproduction"
    note: str = ""


def deviation_percent(measured: float, paper: float | None) -> float:
    """(measured - paper) / |paper| * 100; NaN without a non-zero paper value."""
    if paper is None or paper == 0.0 or not math.isfinite(measured):
        return math.nan
    return (measured - paper) / abs(paper) * 100.0


def _claim(req: Requirement) -> tuple[Any, ...]:
    return (req.metric, req.paper, req.paper_note, req.source, req.op, req.limit)


def rows(catalogue: Mapping[str, Requirement], verdicts: Mapping[str, Sequence[Verdict]],
         metrics: Mapping[str, Mapping[str, float]] | None = None, cpu: str = ""
         ) -> list[ReproductionRow]:
    """One row per paper claim of ``catalogue``; ``verdicts`` by scenario stem (a claim of a
    scenario not in these results is an ``n/a`` row); ``metrics`` by stem for the wall-clock
    solve time shown beside the judged CPU time."""
    groups: dict[tuple[Any, ...], list[Requirement]] = {}
    for req in catalogue.values():
        if req.from_paper:
            groups.setdefault(_claim(req), []).append(req)
    out = []
    for reqs in groups.values():
        req = reqs[0]
        found = []
        for r in reqs:
            v = next((v for v in verdicts.get(r.scenario, ()) if v.id == r.id), None)
            if v is not None:
                found.append((r, v))
        unit = f" {req.unit}" if req.unit else ""
        paper = f"{_fmt(req.paper)}{unit}" if req.paper is not None else req.paper_note
        if req.paper is not None and req.paper_note:
            paper += f" ({req.paper_note})"
        ids = ", ".join(r.id for r in reqs)
        scen = ", ".join(dict.fromkeys(r.scenario for r in reqs))
        if not found:
            out.append(ReproductionRow(ids, scen, req.text, req.source, paper,
                                       req.limit_text(), "—", "—", "n/a", kind=req.kind,
                                       status_text="NOT RUN"))
            continue
        status = min((v.status for _, v in found), key=_ORDER.index)
        worst_r, worst = min(found, key=lambda rv: (
            _ORDER.index(rv[1].status), rv[1].margin if rv[1].margin is not None
            and math.isfinite(rv[1].margin) else -math.inf))
        measured = worst.measured_text()
        if len(found) > 1:
            measured += f" ({worst_r.scenario}, worst of {len(found)})"
        d = deviation_percent(worst.measured if worst.measured is not None else math.nan,
                              req.paper)
        note = ""
        if req.kind == "input":
            note = "scripted input of the scenario: confirms the scenario, not the loop"
        if req.metric == "solve_cpu_time_max" and metrics:
            walls = [(metrics.get(r.scenario, {}).get("solve_time_max"), r.scenario)
                     for r, _ in found]
            walls = [(w, sc) for w, sc in walls if w is not None and math.isfinite(w)]
            if walls:
                w, sc = max(walls)
                note = (f"wall-clock maximum {w * 1e3:.3g} ms ({sc}); judged on thread CPU "
                        f"time" + (f"; CPU: {cpu}" if cpu else ""))
        out.append(ReproductionRow(
            id=ids, scenario=scen, quantity=req.text, source=req.source, paper=paper,
            band=req.limit_text(), measured=measured,
            deviation="—" if math.isnan(d) else f"{d:+.1f} %", status=status,
            margin=worst.margin_text(), kind=req.kind, note=note,
            status_text="INPUT (not counted)" if req.kind == "input" and status == "pass"
            else worst.status_text() if status == worst.status else status.upper()))
    return out


def counts(table: Iterable[ReproductionRow]) -> dict[str, int]:
    """Claims by result; scripted inputs apart (they are not a reproduction)."""
    t = list(table)
    claims = [r for r in t if r.kind != "input"]
    return {"claims": len(claims), "inputs": len(t) - len(claims),
            **{s: sum(r.status == s for r in claims) for s in _ORDER}}


_TEMPLATE = jinja2.Environment(autoescape=True).from_string("""\
<section id="reproduction">
  <h2>Reproduction of the paper</h2>
  {% set c = counts %}
  <p class="sub">Marcano et al., section 4 / Figure 4: one row per claim of the paper, the band
  accepted as reproduced (catalogue limit) and the verdict of the judge (a claim made in several
  scenarios shows its worst value). Of {{ c.claims }} claims: {{ c.pass }} reproduced,
  {{ c.deviation }} not reproduced under an accepted deviation, {{ c.fail }} not reproduced,
  {{ c.not_evaluable }} not evaluable{% if c['n/a'] %}, {{ c['n/a'] }} not run{% endif %};
  {{ c.inputs }} scripted input(s) listed apart.</p>
  <table class="verdicts reproduction">
    <thead><tr><th>claim</th><th>paper</th><th>band</th><th>measured (margin)</th>
      <th>dev.</th><th>result</th></tr></thead>
    {% for r in rows %}
    {% set cls = 'na' if r.status == 'n/a' else r.status %}
    <tr class="{{ cls }}">
      <td><span class="id">{{ r.id }}</span> {{ r.quantity }}
        <div class="evidence">{{ r.source }}; {{ r.scenario }}
          {%- if r.note %}; {{ r.note }}{% endif %}</div></td>
      <td class="num">{{ r.paper }}</td><td class="num">{{ r.band }}</td>
      <td class="num">{{ r.measured }}<div class="evidence">{{ r.margin }}</div></td>
      <td class="num">{{ r.deviation }}</td>
      <td><span class="badge {{ cls }}">{{ r.status_text or (r.status | upper) }}</span></td>
    </tr>
    {% endfor %}
  </table>
</section>
""")


def html(table: Iterable[ReproductionRow]) -> str:
    """The table as an HTML fragment (styled by the report's stylesheet)."""
    t = list(table)
    return _TEMPLATE.render(rows=t, counts=counts(t))
