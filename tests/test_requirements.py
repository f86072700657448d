"""Requirements catalogue: loading, validation errors, verdicts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from reports.requirements import (
    KINDS,
    CatalogueError,
    UnknownRequirementError,
    Verdict,
    evaluate,
    ids_for_scenario,
    load_catalogue,
)


def test_shipped_catalogue_loads_and_is_consistent() -> None:
    cat = load_catalogue()
    assert len(cat) >= 10
    for rid, req in cat.items():
        assert rid == req.id
        assert req.text and req.metric and req.scenario
    # every scenario of the paper has requirements
    for stem in ("overtake_high_risk", "overtake_low_risk", "overtake_return"):
        assert ids_for_scenario(stem, cat)
    # every entry says where it comes from; the paper's numbers sit inside their bands
    assert all(req.source.strip() for req in cat.values())
    paper = {rid: req for rid, req in cat.items() if req.paper is not None}
    assert {"S1-INTENTION", "S1-TASSIST-PEAK", "S1-AY", "S2-TDRIVER", "S2-AY"} <= set(paper)
    assert all(req.check(req.paper) for req in paper.values())
    assert cat["S1-AY"].limit == (4.0, 6.0) and cat["S2-AY"].limit == (1.5, 2.5)
    assert cat["S1-TASSIST-PEAK"].limit == (8.5, 11.5) and cat["S2-TDRIVER"].limit == (4.0, 6.0)
    # MPC feasibility and solve time are judged in every scenario of the paper + lane keeping,
    # the solve time on the maximum (the paper: "always"), as a timing requirement
    for stem in ("overtake_high_risk", "overtake_low_risk", "overtake_return", "lane_keep_curve",
                 "hands_off_lane_keep"):
        metrics = {cat[i].metric: cat[i] for i in ids_for_scenario(stem, cat)}
        assert {"mpc_failed_steps", "solve_cpu_time_max"} <= set(metrics), stem
        assert metrics["solve_cpu_time_max"].kind == "timing"
    # every entry has a kind and an independent monitor (STL, or a second implementation)
    assert all(req.kind in KINDS and (req.stl or req.independent) for req in cat.values())


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "cat.toml"
    p.write_text(body, encoding="utf-8")
    return p


GOOD = """
[[requirement]]
id = "R-LE"
scenario = "s"
text = "at most"
metric = "losa_min"
op = "<="
limit = 1.0
source = "project"
kind = "functional"
stl = "always(LoSA <= 1.0)"

[[requirement]]
id = "R-BT"
scenario = "s"
text = "between"
metric = "t_assist_abs_max"
unit = "N·m"
op = "between"
limit = [8, 15]
source = "paper, Fig. 4"
paper = 10.0
kind = "reproduction"
stl = "(eventually(abs(T_assist) >= 8)) and (always(abs(T_assist) <= 15))"

[[requirement]]
id = "R-GT"
scenario = "s"
text = "strictly above"
metric = "ay_abs_max"
op = ">"
limit = 0
source = "paper, text"
paper_note = "always positive"
kind = "reproduction"
independent = "driver_above_4"
"""


@pytest.mark.parametrize(
    ("m1", "m2", "m3", "expected"),
    [
        (1.0, 8.0, 1e-9, [True, True, True]),  # boundaries: <= and between are inclusive
        (1.0000001, 15.0, 0.0, [False, True, False]),  # > is strict
        (-5.0, 15.01, 3.0, [True, False, True]),
    ],
)
def test_evaluate_operators(tmp_path: Path, m1: float, m2: float, m3: float,
                            expected: list[bool]) -> None:
    cat = load_catalogue(_write(tmp_path, GOOD))
    verdicts = evaluate(["R-LE", "R-BT", "R-GT"],
                        {"losa_min": m1, "t_assist_abs_max": m2, "ay_abs_max": m3}, cat)
    assert [v.passed for v in verdicts] == expected
    assert [v.measured for v in verdicts] == [m1, m2, m3]
    for v in verdicts:
        assert (v.reason == "") == v.passed


def test_missing_and_nan_metrics_are_not_evaluable_with_reason(tmp_path: Path) -> None:
    cat = load_catalogue(_write(tmp_path, GOOD))
    v_missing, v_nan, v_str = evaluate(["R-LE", "R-BT", "R-GT"],
                                       {"t_assist_abs_max": math.nan, "ay_abs_max": "oops"}, cat)
    assert {v.status for v in (v_missing, v_nan, v_str)} == {"not_evaluable"}
    assert not any(v.passed or v.ok for v in (v_missing, v_nan, v_str))
    assert "'losa_min' was not measured" in v_missing.reason
    assert "not evaluable" in v_nan.reason
    assert "not a number" in v_str.reason
    # JSON-serialisable without NaN, and round-trips
    text = json.dumps([v.to_dict() for v in (v_missing, v_nan, v_str)], allow_nan=False)
    back = [Verdict.from_dict(d) for d in json.loads(text)]
    assert back[1].measured is None and back[1].limit == (8.0, 15.0)
    assert back[0] == v_missing


def test_unknown_id_is_named(tmp_path: Path) -> None:
    cat = load_catalogue(_write(tmp_path, GOOD))
    with pytest.raises(UnknownRequirementError, match="'NOPE-1'.*catalogue has R-LE"):
        evaluate(["R-LE", "NOPE-1"], {"losa_min": 0.0}, cat)


def test_limit_text(tmp_path: Path) -> None:
    cat = load_catalogue(_write(tmp_path, GOOD))
    assert cat["R-LE"].limit_text() == "≤ 1"
    assert cat["R-BT"].limit_text() == "between 8 and 15 N·m"


@pytest.mark.parametrize(
    ("mutation", "message"),
    [
        (('op = "<="', 'op = "=="'), r"requirement 'R-LE': key 'op' is '=='"),
        (('limit = [8, 15]', 'limit = 8'), r"'R-BT': key 'limit' must be \[low, high\]"),
        (('limit = [8, 15]', 'limit = [15, 8]'), r"'R-BT': key 'limit' has low"),
        (('metric = "ay_abs_max"\n', ''), r"requirement 'R-GT': missing key 'metric'"),
        (('limit = 0\n', 'limit = "zero"\n'), r"'R-GT': key 'limit': expected a number"),
        (('id = "R-GT"', 'id = "R-LE"'), r"'R-LE': duplicate id"),
        (('unit = "N·m"', 'units = "N·m"'), r"'R-BT': unknown key\(s\) 'units'"),
        (('source = "project"\n', ''), r"requirement 'R-LE': missing key 'source'"),
        (('source = "project"', 'source = " "'), r"'R-LE': key 'source' must be a non-empty"),
        (('paper = 10.0', 'paper = "ten"'), r"'R-BT': key 'paper': expected a number"),
        (('paper = 10.0', 'paper = 16.0'), r"'R-BT': key 'paper': the paper's value 16 is "
                                            r"outside the acceptance band \(between 8 and 15"),
        (('paper_note = "always positive"', 'paper_note = 1'), r"'R-GT': key 'paper_note' must"),
    ],
)
def test_malformed_catalogue_names_file_id_and_key(tmp_path: Path, mutation: tuple[str, str],
                                                   message: str) -> None:
    old, new = mutation
    assert old in GOOD
    path = _write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(CatalogueError, match=message) as info:
        load_catalogue(path)
    assert str(path) in str(info.value)


def test_missing_catalogue_file(tmp_path: Path) -> None:
    with pytest.raises(CatalogueError, match="not found"):
        load_catalogue(tmp_path / "nope.toml")


def test_infinite_metric_fails_with_readable_reason(tmp_path: Path) -> None:
    # e.g. a rise time that was never reached is measured as +inf
    cat = load_catalogue(_write(tmp_path, GOOD))
    (v,) = evaluate(["R-LE"], {"losa_min": math.inf}, cat)
    assert not v.passed and v.status == "fail" and "never reached (inf)" in v.reason
    assert json.loads(json.dumps(v.to_dict(), allow_nan=False))["measured"] is None
