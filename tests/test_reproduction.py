"""The report's "reproduction of the paper" table: rows from the catalogue and the metrics."""

from __future__ import annotations

import math

import pytest

from reports import reproduction
from reports.requirements import Requirement, load_catalogue

CAT = {
    "A": Requirement("A", "s1", "peak torque", "tq", "between", (8.5, 11.5), "N·m",
                     source="paper Fig. 4", paper=10.0),
    "B": Requirement("B", "s1", "always feasible", "fails", "<=", 0.0, source="paper text",
                     paper_note="always feasible"),
    "C": Requirement("C", "s1", "project only", "x", "<=", 1.0),
    "D": Requirement("D", "s2", "manual at the end", "losa", "<=", 0.05, source="paper",
                     paper=0.0),
}


def test_rows_deviation_band_and_verdict() -> None:
    rows = {r.id: r for r in reproduction.rows(CAT, {"s1": {"tq": 12.0, "fails": 0.0}})}
    assert set(rows) == {"A", "B", "D"}  # "C" is the project's, not the paper's
    a = rows["A"]
    assert (a.paper, a.band, a.measured) == ("10 N·m", "between 8.5 and 11.5 N·m", "12 N·m")
    assert a.deviation == "+20.0 %" and a.status == "fail"
    b = rows["B"]
    assert b.paper == "always feasible" and b.deviation == "—" and b.status == "pass"
    assert rows["D"].status == "n/a" and rows["D"].measured == "—"  # scenario not run


def test_deviation_percent() -> None:
    assert reproduction.deviation_percent(4.5, 5.0) == pytest.approx(-10.0)
    assert reproduction.deviation_percent(-4.5, -5.0) == pytest.approx(10.0)
    assert math.isnan(reproduction.deviation_percent(0.01, 0.0))
    assert math.isnan(reproduction.deviation_percent(1.0, None))


def test_missing_metric_fails_and_html_lists_every_row() -> None:
    rows = reproduction.rows(CAT, {"s1": {"tq": math.nan}, "s2": {"losa": 0.0}})
    assert {r.id: r.status for r in rows} == {"A": "fail", "B": "fail", "D": "pass"}
    html = reproduction.html(rows)
    assert html.count("<tr class=") == 3 and "Reproduction of the paper" in html
    assert "2 of 3" not in html and "1 of 3" in html


def test_shipped_catalogue_has_the_issue_rows() -> None:
    ids = {r.id for r in reproduction.rows(load_catalogue(), {})}
    assert {"S1-INTENTION", "S1-AY", "S1-TASSIST-PEAK", "S1-MPC-SOLVE-TIME", "S2-TDRIVER",
            "S2-TDRIVER-BRIEF", "S2-AY", "S3-LOSA-NO-STEP"} <= ids
