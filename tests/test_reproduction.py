"""The report's "reproduction of the paper" table: one row per claim of the paper, from the
verdicts of the one judge (nothing is judged again here)."""

from __future__ import annotations

import datetime as dt
import math

import pytest

from reports import reproduction
from reports.deviations import Deviation
from reports.judge import judge
from reports.requirements import Requirement, load_catalogue

CAT = {
    "A": Requirement("A", "s1", "peak torque", "t_assist_abs_max", "between", (8.5, 11.5),
                     "N·m", source="paper Fig. 4", paper=10.0, kind="reproduction"),
    "B1": Requirement("B1", "s1", "always feasible", "mpc_failed_steps", "<=", 0.0,
                      source="paper text", paper_note="always feasible"),
    "B2": Requirement("B2", "s2", "always feasible", "mpc_failed_steps", "<=", 0.0,
                      source="paper text", paper_note="always feasible"),
    "C": Requirement("C", "s1", "project only", "ay_abs_max", "<=", 1.0),
    "D": Requirement("D", "s3", "manual at the end", "losa_final", "<=", 0.05, source="paper",
                     paper=0.0, kind="reproduction"),
    "E": Requirement("E", "s1", "intention at 16 s", "t_intention", "between", (15.0, 17.0),
                     "s", source="paper", paper=16.0, kind="input"),
}


def _verdicts(stem: str, metrics: dict[str, float], devs=None):
    ids = [r.id for r in CAT.values() if r.scenario == stem]
    return judge(ids, metrics, catalogue=CAT, scenario=stem, deviations=devs, monitor=False,
                 today=dt.date(2026, 6, 1))


def test_one_row_per_claim_with_the_worst_verdict() -> None:
    v = {"s1": _verdicts("s1", {"t_assist_abs_max": 12.0, "mpc_failed_steps": 0.0,
                                "ay_abs_max": 0.5, "t_intention": 16.0}),
         "s2": _verdicts("s2", {"mpc_failed_steps": 3.0})}
    rows = {r.id: r for r in reproduction.rows(CAT, v)}
    # "C" is the project's, not the paper's; B1 and B2 are one claim made in two scenarios
    assert set(rows) == {"A", "B1, B2", "D", "E"}
    a = rows["A"]
    assert (a.paper, a.band, a.measured) == ("10 N·m", "between 8.5 and 11.5 N·m", "12 N·m")
    assert a.deviation == "+20.0 %" and a.status == "fail" and a.margin == "-0.5 N·m"
    b = rows["B1, B2"]  # the worst of the two: S2 failed 3 steps
    assert b.status == "fail" and b.measured.startswith("3 (s2, worst of 2)")
    assert rows["D"].status == "n/a" and rows["D"].measured == "—"  # scenario not run
    assert rows["E"].status_text == "INPUT (not counted)" and "scripted" in rows["E"].note
    c = reproduction.counts(rows.values())
    assert (c["claims"], c["inputs"], c["fail"], c["n/a"]) == (3, 1, 2, 1)


def test_rows_show_the_judges_status_not_their_own() -> None:
    dev = Deviation("DEV-7", "A", "s1", (11.5, 13.0), "analysed", ("x",), "me",
                    dt.date(2026, 1, 1), dt.date(2026, 12, 31))
    v = {"s1": _verdicts("s1", {"t_assist_abs_max": 12.0, "mpc_failed_steps": 0.0,
                                "t_intention": math.nan}, {"DEV-7": dev})}
    rows = {r.id: r for r in reproduction.rows(CAT, v)}
    assert rows["A"].status == "deviation" and rows["A"].status_text == (
        "ACCEPTED DEVIATION (DEV-7)")
    assert rows["E"].status == "not_evaluable"
    html = reproduction.html(rows.values())
    assert "ACCEPTED DEVIATION (DEV-7)" in html and "NOT EVALUABLE" in html


def test_deviation_percent() -> None:
    assert reproduction.deviation_percent(4.5, 5.0) == pytest.approx(-10.0)
    assert reproduction.deviation_percent(-4.5, -5.0) == pytest.approx(10.0)
    assert math.isnan(reproduction.deviation_percent(0.01, 0.0))
    assert math.isnan(reproduction.deviation_percent(1.0, None))


def test_shipped_catalogue_has_the_paper_claims_once() -> None:
    rows = reproduction.rows(load_catalogue(), {})
    ids = {i for r in rows for i in r.id.split(", ")}
    assert {"S1-INTENTION", "S1-AY", "S1-TASSIST-PEAK", "S1-LOHA-START", "S1-MPC-SOLVE-TIME",
            "S2-TDRIVER", "S2-TDRIVER-BRIEF", "S2-AY", "S3-LOSA-NO-STEP", "S3-LOSA-NO-RELAPSE",
            "S3-LOHA-LOW", "S3-OMEGA-LOW"} <= ids
    # the MPC claims of S1-S3 are one row each, not one per scenario
    feas = [r for r in rows if "MPC-FEASIBLE" in r.id]
    assert len(feas) == 1 and feas[0].id.count("MPC-FEASIBLE") == 3
    assert not any(r.id.startswith(("LK-", "HO-")) for r in rows)
