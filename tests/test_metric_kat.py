"""The metrics' known-answer tests (harness/validation/metric_kat.py): every case passes, every
metric has one, and a broken metric is caught."""

from __future__ import annotations

import math

import pytest

import reports.metrics as M
from harness.validation import metric_kat as K


def test_every_known_answer_holds() -> None:
    results = K.run_known_answers()
    assert len(results) == len(K.CASES)
    failed = [f"{r.metric}: {r.name}: {r.note}" for r in results if not r.passed]
    assert not failed, "\n".join(failed)


def test_every_metric_has_a_known_answer() -> None:
    assert K.uncovered_metrics() == set()
    # and the not-evaluable side is covered too: each metric that can be NaN has a NaN case
    nan_cases = {c.metric for c in K.CASES if math.isnan(c.expected)}
    assert {"omega_damping_released", "losa_min_after_auto", "recovery_time_0p3",
            "loha_rise_time", "t_release", "window_start"} <= nan_cases


def test_a_metric_added_without_a_case_is_uncovered(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(M, "METRIC_NAMES", M.METRIC_NAMES | {"new_metric"})
    assert K.uncovered_metrics() == {"new_metric"}


def test_damping_cases_span_zeta_and_sampling() -> None:
    zetas = {round(c.expected, 3) for c in K.CASES if c.metric == "omega_damping_released"
             and c.name.startswith("damped 4 Hz")}
    assert {0.1, 0.3, 0.5, 0.7, 0.9} <= zetas
    steps = {c.name.rsplit(" ", 2)[-2] for c in K.CASES if c.name.startswith("damped 4 Hz")}
    assert steps == {"10", "1"}  # ms: as recorded and at the LoHA loop's step


def _break(monkeypatch: pytest.MonkeyPatch, how: str) -> None:
    if how == "pass by default":
        real = M.damping

        def old(t, x, significant=M.SIGNIFICANT, floor=0.0):  # noqa: ANN001, ANN202
            d = real(t, x, significant, floor)
            return d if not math.isnan(d.zeta) else M.Damping(1.0, "", d.extrema, 0)

        monkeypatch.setattr(M, "damping", old)
    elif how == "raw sample peaks":  # no refinement between samples
        monkeypatch.setattr(M, "_vertex", lambda t, x, i: float(x[i]))
    elif how == "rise ignored":
        monkeypatch.setattr(M, "_max_rise", lambda x: (0.0, -1))
    elif how == "effort threshold 4.5":
        monkeypatch.setattr(M, "DRIVER_EFFORT_HIGH", 4.5)
    elif how == "relapse from the start":  # min over the whole window, not after automated
        monkeypatch.setattr(M, "LOSA_AUTO", -1.0)
    elif how == "instant off by one sample":
        real_tt = M._Run.tt
        monkeypatch.setattr(M._Run, "tt", lambda self, i: real_tt(self, min(i + 1,
                                                                            len(self.t) - 1)))
    else:
        raise AssertionError(how)


@pytest.mark.parametrize(("how", "metric"), [
    ("pass by default", "omega_damping_released"),
    ("raw sample peaks", "omega_damping_released"),
    ("rise ignored", "losa_max_rise"),
    ("effort threshold 4.5", "t_driver_above_4_duration"),
    ("relapse from the start", "losa_min_after_auto"),
    ("instant off by one sample", "t_assist_abs_max"),
])
def test_a_broken_metric_is_caught(monkeypatch: pytest.MonkeyPatch, how: str,
                                   metric: str) -> None:
    assert all(r.passed for r in K.run_known_answers() if r.metric == metric)
    _break(monkeypatch, how)
    failed = [r for r in K.run_known_answers() if not r.passed]
    assert any(r.metric == metric for r in failed), how
    assert all(r.note for r in failed)  # each failure says what is wrong


def test_validate_family_reports_each_case() -> None:
    sec = K.check_metric_kat()
    assert sec.title == "Metric known answers" and sec.status == "pass"
    assert len(sec.rows) == len(K.CASES) + 1  # + the coverage row
    assert sec.rows[-1].id == "KAT-COVER" and sec.rows[-1].status == "pass"
    assert len({r.id for r in sec.rows}) == len(sec.rows)  # stable, unique IDs
    assert all(r.time_s is not None for r in sec.rows)
    nan_row = next(r for r, c in zip(sec.rows, K.CASES, strict=False) if math.isnan(c.expected))
    assert nan_row.measured == "not evaluable" == nan_row.limit


def test_validate_family_fails_on_a_broken_metric(monkeypatch: pytest.MonkeyPatch) -> None:
    _break(monkeypatch, "pass by default")
    sec = K.check_metric_kat()
    assert sec.status == "fail"
    bad = [r for r in sec.rows if r.status == "fail"]
    assert bad and all("omega_damping_released" in r.text and r.reason for r in bad)
