"""The "reproduction of the paper" table: every catalogue requirement that carries the paper's
value (``paper``) or claim (``paper_note``), next to what this run measured.

Rows come from the catalogue and the measured metrics only (no simulation): quantity, the
paper's value, the acceptance band (the requirement's limit), the measured value, the
deviation from the paper's value in % (when the paper gives a non-zero number) and the verdict.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import jinja2

from reports.requirements import Requirement, _fmt


@dataclass(frozen=True)
class ReproductionRow:
    id: str
    scenario: str
    quantity: str
    source: str
    paper: str
    band: str
    measured: str
    deviation: str  # "+12.3 %", or "—" when the paper gives no non-zero number
    status: str  # pass | fail | n/a


def deviation_percent(measured: float, paper: float | None) -> float:
    """(measured - paper) / |paper| * 100; NaN without a non-zero paper value."""
    if paper is None or paper == 0.0 or not math.isfinite(measured):
        return math.nan
    return (measured - paper) / abs(paper) * 100.0


def rows(catalogue: Mapping[str, Requirement],
         metrics: Mapping[str, Mapping[str, float]]) -> list[ReproductionRow]:
    """One row per paper-sourced requirement; ``metrics`` = measured metrics by scenario stem
    (a scenario not in ``metrics`` gives an ``n/a`` row)."""
    out = []
    for req in catalogue.values():
        if not req.from_paper:
            continue
        unit = f" {req.unit}" if req.unit else ""
        paper = f"{_fmt(req.paper)}{unit}" if req.paper is not None else req.paper_note
        if req.paper is not None and req.paper_note:
            paper += f" ({req.paper_note})"
        m = metrics.get(req.scenario)
        value = None if m is None else m.get(req.metric)
        if value is None or not isinstance(value, int | float) or math.isnan(value):
            measured, dev, status = "—", "—", "n/a" if m is None else "fail"
        else:
            measured = f"{_fmt(value)}{unit}"
            d = deviation_percent(float(value), req.paper)
            dev = "—" if math.isnan(d) else f"{d:+.1f} %"
            status = "pass" if req.check(float(value)) else "fail"
        out.append(ReproductionRow(id=req.id, scenario=req.scenario, quantity=req.text,
                                   source=req.source, paper=paper, band=req.limit_text(),
                                   measured=measured, deviation=dev, status=status))
    return out


_TEMPLATE = jinja2.Environment(autoescape=True).from_string("""\
<section id="reproduction">
  <h2>Reproduction of the paper</h2>
  <p class="sub">Marcano et al., section 4 / Figure 4: the paper's values and claims, the band
  accepted as reproduced (catalogue limit), this run's measurement.
  {{ rows | selectattr("status", "equalto", "pass") | list | length }} of {{ rows | length }}
  reproduced.</p>
  <table class="verdicts">
    <tr><th>ID</th><th>quantity</th><th>paper</th><th>band</th><th>measured</th>
      <th>deviation</th><th>result</th></tr>
    {% for r in rows %}
    <tr class="{{ 'na' if r.status == 'n/a' else r.status }}">
      <td class="id">{{ r.id }}</td>
      <td>{{ r.quantity }}<div class="evidence">{{ r.source }}; scenario {{ r.scenario }}</div></td>
      <td class="num">{{ r.paper }}</td><td class="num">{{ r.band }}</td>
      <td class="num">{{ r.measured }}</td><td class="num">{{ r.deviation }}</td>
      {% set cls = 'na' if r.status == 'n/a' else r.status %}
      <td><span class="badge {{ cls }}">{{ r.status | upper }}</span></td>
    </tr>
    {% endfor %}
  </table>
</section>
""")


def html(table: Iterable[ReproductionRow]) -> str:
    """The table as an HTML fragment (styled by the report's stylesheet)."""
    return _TEMPLATE.render(rows=list(table))
