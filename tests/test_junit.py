"""JUnit output (docs/results-format.md, "JUnit"): suite attributes, each case's own measured
time, messages with values and units, accepted deviations and not-evaluable verdicts, and the
one junit.xml of the report holding the scenario, validation and regression suites.

Times are checked against clocks read around the code under test (the cases' times cannot add
up to more than the wall time that passed), never against fixed numbers.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import socket
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from test_reports_synth import make_results, synth_series

from harness.validation import common
from harness.validation.suite import junit_suites as validation_suites
from harness.validation.suite import write_validation
from reports import baseline, regress, report
from reports.evidence import load_regression, load_validation
from reports.html import Row, Section
from reports.junit import (
    NOT_MEASURED,
    Case,
    Suite,
    failure_message,
    read_junit,
    to_xml,
    validate_junit,
    write_junit,
)
from reports.requirements import load_catalogue
from reports.timeseries import read_timeseries, write_timeseries

TIME = re.compile(r"^\d+\.\d{6}$")  # plain decimal, µs resolution


def _props(suite: ET.Element) -> dict[str, str]:
    return {p.get("name"): p.get("value") for p in suite.iter("property")}


def test_suites_carry_id_hostname_timestamp_and_each_case_its_own_time(tmp_path: Path) -> None:
    suites = [Suite("a", [Case("c1", "k.a", "pass", time=0.25),
                          Case("c2", "k.a", "fail", message="m", time=1e-6)],
                    timestamp="2026-12-13T10:00:00+02:00"),
              Suite("b", [Case("c3", "k.b", "pass", time=3.5)], hostname="rig-7")]
    path = write_junit(tmp_path / "j.xml", suites)
    validate_junit(path)
    root = ET.parse(path).getroot()
    a, b = root.findall("testsuite")
    assert (a.get("id"), b.get("id")) == ("0", "1")
    assert a.get("hostname") == socket.gethostname() and b.get("hostname") == "rig-7"
    assert a.get("timestamp") == "2026-12-13T08:00:00"  # 10:00 at +02:00, in UTC
    assert [c.get("time") for c in a.iter("testcase")] == ["0.250000", "0.000001"]
    assert a.get("time") == "0.250001" and root.get("time") == "3.750001"
    assert all(TIME.match(el.get("time")) for el in root.iter() if el.get("time"))


def test_read_junit_inverts_write_junit(tmp_path: Path) -> None:
    suites = [Suite("s", [Case("ok", "k", "pass", time=0.5, output="fine",
                               properties={"measured": "1 m"}),
                          Case("bad", "k", "fail", message="measured 3 m, required ≤ 1 m",
                               details="d", time=0.125, failure_type="not_evaluable"),
                          Case("dev", "k", "n/a", message="accepted deviation DEV-9: why"),
                          Case("run", "k", "error", message="aborted")],
                    properties={"p": "v"}, timestamp="2026-01-02T03:04:05", hostname="h")]
    first = write_junit(tmp_path / "1.xml", suites).read_bytes()
    again = write_junit(tmp_path / "2.xml", read_junit(tmp_path / "1.xml")).read_bytes()
    assert again == first


def test_failure_message_gives_values_with_units() -> None:
    # the judge's reason restates the numbers without the unit: the message carries both
    assert failure_message("2.434 m/s²", "between 4 and 6 m/s²",
                           "measured 2.434, required between 4 and 6 m/s²") == (
        "measured 2.434 m/s², required between 4 and 6 m/s²")
    assert failure_message("7 N·m", "≤ 5 N·m", "clipped at the end stop") == (
        "measured 7 N·m, required ≤ 5 N·m: clipped at the end stop")
    assert failure_message("—", "≥ 0.9", "no release in this run") == "no release in this run"


# --- scenario suites ------------------------------------------------------------------------


def _row(rid: str, status: str, measured: str, limit: str, reason: str = "") -> SimpleNamespace:
    return SimpleNamespace(id=rid, text=f"text of {rid}", source="", scenario="S9",
                           metric="m", signals="ay", window="0.00 – 10.00 s", measured=measured,
                           t_extreme="3.00 s", limit=limit, status=status, reason=reason)


def test_scenario_cases_are_timed_by_their_own_evaluation(tmp_path: Path) -> None:
    from reports.deviations import load_register

    dev_id, dev = next(iter(load_register().items()))
    folder = tmp_path / "s9"
    folder.mkdir()
    eval_s = {"A": 0.0123, "B": 0.5, "D": 2e-6}  # C: not recorded
    (folder / "metrics.json").write_text(json.dumps({"verdicts": [
        {"id": rid, **({"eval_s": eval_s[rid]} if rid in eval_s else {})}
        for rid in "ABCD"]}))
    verdicts = [SimpleNamespace(id="A", status="pass", margin=0.25, unit="m/s²", eval_s=0.0),
                SimpleNamespace(id="B", status="fail", margin=-2.0, unit="m/s²", eval_s=0.0),
                SimpleNamespace(id="C", status="not_evaluable", margin=None, unit="", eval_s=0.0),
                SimpleNamespace(id="D", status="deviation", deviation=dev_id, margin=-1.6,
                                unit="m/s²", eval_s=0.0)]
    rows = [_row("A", "pass", "4.75 m/s²", "≤ 5 m/s²"),
            _row("B", "fail", "7 m/s²", "≤ 5 m/s²", "measured 7, required ≤ 5 m/s²"),
            _row("C", "fail", "—", "≥ 0.9", "no release in this run"),
            _row("D", "fail", "2.4 m/s²", "between 4 and 6 m/s²")]
    run = {"date": "2026-12-13T08:00:00Z", "wall_time_s": 0.75, "completed": True}
    res = SimpleNamespace(stem="s9", folder=folder, run=run, verdicts=verdicts, run_error=None)
    view = SimpleNamespace(res=res, rows=rows, title="S9: synthetic")
    path = write_junit(tmp_path / "j.xml", report.junit_suites([view], [], "ab" * 32))
    validate_junit(path)
    suite = ET.parse(path).getroot().find("testsuite")
    assert suite.get("name") == "scmil.scenario.s9"
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert list(cases) == ["RUN", "A", "B", "C", "D"]
    assert {c.get("classname") for c in cases.values()} == {"scmil.s9"}  # the matrix's names
    # each case its own measured time: the run's wall time, each verdict's eval_s
    assert [float(c.get("time")) for c in cases.values()] == pytest.approx(
        [0.75, 0.0123, 0.5, 0.0, 2e-6], abs=1e-6)
    assert float(suite.get("time")) == pytest.approx(0.75 + sum(eval_s.values()), abs=1e-6)
    props = _props(suite)
    assert props["C.time"] == NOT_MEASURED and "A.time" not in props
    assert (suite.get("failures"), suite.get("skipped"), suite.get("errors")) == ("2", "1", "0")
    assert cases["A"].find("failure") is None and props["A.margin"] == "0.25 m/s²"
    fail = cases["B"].find("failure")
    assert fail.get("type") == "RequirementFailed"
    assert fail.get("message") == "measured 7 m/s², required ≤ 5 m/s²"
    ne = cases["C"].find("failure")  # not evaluable is no pass: a failure with the reason
    assert ne.get("type") == "not_evaluable" and "no release in this run" in ne.get("message")
    skipped = cases["D"].find("skipped")  # analysed and accepted: skipped, naming it
    assert skipped.get("message").startswith(f"accepted deviation {dev_id}: {dev.rationale}")
    assert "measured 2.4 m/s²" in skipped.get("message")
    assert props["D.deviation"] == dev_id


def test_a_scenario_without_requirements_reports_its_run(tmp_path: Path) -> None:
    """The manual baseline has no requirements: its suite holds RUN, timed by the run."""
    res = SimpleNamespace(stem="manual", folder=tmp_path, verdicts=[], run_error=None,
                          run={"date": "2026-12-13T08:00:00Z", "wall_time_s": 0.36})
    aborted = SimpleNamespace(stem="cut", folder=tmp_path, verdicts=[], run={},
                              run_error="SimulationError: vx not finite")
    suites = report.junit_suites([SimpleNamespace(res=res, rows=[], title="manual"),
                                  SimpleNamespace(res=aborted, rows=[], title="cut")], [], "x")
    path = write_junit(tmp_path / "j.xml", suites)
    validate_junit(path)
    ok, cut = ET.parse(path).getroot().findall("testsuite")
    run = ok.find("testcase")
    assert (run.get("name"), run.get("time"), ok.get("tests")) == ("RUN", "0.360000", "1")
    assert cut.find("testcase/error").get("message") == "SimulationError: vx not finite"
    assert _props(cut)["RUN.time"] == NOT_MEASURED  # no wall time recorded: not made up


# --- regression and validation suites ---------------------------------------------------------


@pytest.fixture()
def regress_setup(tmp_path: Path) -> tuple[Path, Path]:
    results = make_results(tmp_path / "results")
    bases = tmp_path / "baselines"
    bases.mkdir()
    shutil.copy(regress.REPO_BASELINES / "tolerances.toml", bases / "tolerances.toml")
    with contextlib.redirect_stdout(io.StringIO()):
        assert baseline.main([str(results), "--baselines", str(bases)]) == 0
    return results, bases


def test_regression_cases_time_each_comparison(regress_setup: tuple[Path, Path],
                                               tmp_path: Path) -> None:
    results, bases = regress_setup
    s = synth_series()
    s["e_y"] = s["e_y"] + 0.2  # out of its tube everywhere
    write_timeseries(results / "overtake_low_risk" / "timeseries.csv", s, digits=12)
    junit = tmp_path / "regress.xml"
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        assert regress.main([str(results), "--baselines", str(bases), "--junit",
                             str(junit)]) == 1
    elapsed = time.perf_counter() - t0
    validate_junit(junit)
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite.get("name") == "scmil.regression.overtake_low_risk"
    times = [float(c.get("time")) for c in suite.iter("testcase")]
    n = len(regress.load_tolerances(bases / "tolerances.toml").signals)
    assert len(times) == n and all(t > 0 for t in times)
    assert sum(times) < elapsed  # the comparisons alone, inside the command's wall time
    # the tube's half-width by hand from tolerances.toml's e_y entry: max(1 cm, 1 % of range)
    base = read_timeseries(bases / "overtake_low_risk.csv")["e_y"]
    width = max(0.01, 0.01 * float(np.ptp(base)))
    msg = suite.find("testcase[@name='e_y']/failure").get("message")
    assert f"samples outside the tube (tube ±{width:.4g} m, ±0.01 s)" in msg
    worst = re.search(r"worst ([0-9.e-]+) m outside", msg)
    assert worst and float(worst.group(1)) == pytest.approx(0.2 - width, abs=1e-3)


def test_validation_checks_are_timed_each(tmp_path: Path) -> None:
    t0 = time.perf_counter()
    common.start_timing()
    time.sleep(0.02)
    a = common.check_row("X-A", "a within 1 m", 2.0, 1.0, unit="m")
    time.sleep(0.05)
    b = common.na_row("X-B", "b", "part not built")
    elapsed = time.perf_counter() - t0
    c = Row(id="X-C", text="c", measured="yes", limit="yes", status="pass")  # not timed
    assert a.time_s >= 0.02 and b.time_s >= 0.05 and a.time_s + b.time_s <= elapsed
    sec = Section(anchor="x", title="X", rows=[a, b, c], elapsed=elapsed,
                  started="2026-12-13T08:00:00+00:00")
    path = write_junit(tmp_path / "v.xml", validation_suites([sec]))
    validate_junit(path)
    suite = ET.parse(path).getroot().find("testsuite")
    assert (suite.get("name"), suite.get("timestamp")) == ("scmil.validation.x",
                                                           "2026-12-13T08:00:00")
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert float(cases["X-A"].get("time")) == pytest.approx(a.time_s, abs=1e-6)
    assert cases["X-A"].find("failure").get("message") == "measured 2 m, required ≤ 1 m"
    assert cases["X-B"].find("skipped").get("message") == "not available: part not built"
    assert _props(suite)["X-C.time"] == NOT_MEASURED


# --- the one file CI reads --------------------------------------------------------------------


def test_report_junit_holds_scenarios_validation_and_regression(
        regress_setup: tuple[Path, Path], tmp_path: Path) -> None:
    results, bases = regress_setup
    rows = [common.check_row("V-1", "error within 1e-6", 1e-9, 1e-6),
            common.check_row("V-2", "order at least 0.8", 0.5, 0.8, op=">=")]
    write_validation([Section(anchor="fam", title="Family", rows=rows, elapsed=0.5,
                              started="2026-12-13T09:00:00+00:00")], results / "validation")
    with contextlib.redirect_stdout(io.StringIO()):
        regress.main([str(results), "--baselines", str(bases), "--junit",
                      str(results / "regress.xml")])
    out = tmp_path / "out"
    paths = report.write_report(results, out)
    validate_junit(paths["junit"])
    root = ET.parse(paths["junit"]).getroot()
    suites = {s.get("name"): s for s in root.iter("testsuite")}
    assert [s.get("id") for s in root.iter("testsuite")] == [str(i) for i in range(len(suites))]
    # the same checks, verdicts and times as the evidence files the report hashes
    val = load_validation(None, results, out)
    reg = load_regression(None, results, out)
    fam = suites["scmil.validation.fam"]
    assert [c.get("name") for c in fam.iter("testcase")] == [c.id for c in val.checks]
    assert fam.get("failures") == str(val.counts["fail"]) == "1"
    assert fam.get("timestamp") == "2026-12-13T09:00:00"
    src = {c.get("name"): c.get("time") for c in
           ET.parse(results / "validation" / "validation.xml").iter("testcase")}
    assert {c.get("name"): c.get("time") for c in fam.iter("testcase")} == src
    regr = suites["scmil.regression.overtake_low_risk"]
    assert len(regr.findall("testcase")) == len(reg.checks) > 0
    assert {c.get("classname") for c in regr.iter("testcase")} == {regr.get("name")}
    assert "scmil.scenario.overtake_low_risk" in suites
    # every catalogue requirement is the case the report's requirement table names it by
    # (classname scmil.<scenario>, name <ID>), covered by these results or not
    tests = {(c.get("classname"), c.get("name")) for c in root.iter("testcase")}
    assert {(f"scmil.{r.scenario}", r.id) for r in load_catalogue().values()} <= tests


def test_report_junit_from_validation_json_alone(tmp_path: Path) -> None:
    """A validation folder without validation.xml: its checks, untimed (said so)."""
    results = make_results(tmp_path / "results")
    (results / "validation").mkdir()
    (results / "validation" / "validation.json").write_text(json.dumps({"checks": [
        {"section": "MPC", "id": "IND-MPC-QP", "text": "QP vs OSQP", "status": "fail",
         "measured": "0.6 N·m", "limit": "≤ 1e-06 N·m", "reason": "measured 0.6"}]}))
    paths = report.write_report(results, tmp_path / "out")
    validate_junit(paths["junit"])
    suite = next(s for s in ET.parse(paths["junit"]).getroot().iter("testsuite")
                 if s.get("name") == "scmil.validation.mpc")
    assert suite.find("testcase/failure").get("message") == (
        "measured 0.6 N·m, required ≤ 1e-06 N·m")
    assert _props(suite)["IND-MPC-QP.time"] == NOT_MEASURED


def test_times_are_plain_decimals_for_jenkins(tmp_path: Path) -> None:
    root = to_xml([Suite("s", [Case("c", "k", "pass", time=t)
                               for t in (1e-9, 12345.678901234, np.float64(2.5e-5))])])
    assert [c.get("time") for c in root.iter("testcase")] == ["0.000000", "12345.678901",
                                                              "0.000025"]
