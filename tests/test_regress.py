"""`scmil regress` / `scmil baseline update` on synthetic results (the tube algorithm itself).

Closed-loop regression on real runs (a model change is caught, the unchanged toolchain passes)
is in tests/test_regress_closed_loop.py.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import validate_signal
from test_reports_synth import make_results, synth_series

from harness.commands import cli
from reports import baseline, regress
from reports.regress import REPO_BASELINES, Tolerance, compare_signal, load_tolerances, tube
from reports.timeseries import read_timeseries, write_timeseries

STEM = "overtake_low_risk"


@pytest.fixture()
def setup(tmp_path: Path) -> tuple[Path, Path]:
    results = make_results(tmp_path / "results")
    bases = tmp_path / "baselines"
    bases.mkdir()
    shutil.copy(REPO_BASELINES / "tolerances.toml", bases / "tolerances.toml")
    assert baseline.main([str(results), "--baselines", str(bases)]) == 0
    return results, bases


def _edit(results: Path, fn) -> None:
    csv = results / STEM / "timeseries.csv"
    s = read_timeseries(csv)
    fn(s)
    write_timeseries(csv, s, digits=12)


def test_unchanged_results_pass(setup: tuple[Path, Path],
                                capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup
    base = read_timeseries(bases / f"{STEM}.csv")
    assert np.allclose(np.diff(base["time"]), 0.05)  # downsampled to rate_hz = 20
    capsys.readouterr()
    assert regress.main([str(results), "--baselines", str(bases)]) == 0
    out = capsys.readouterr().out
    n = len(load_tolerances(bases / "tolerances.toml").signals)
    assert f"{STEM}: {n}/{n} signals inside their tubes" in out and "regress: PASS" in out
    assert "  PASS  e_y" in out


def test_deviation_fails_naming_only_the_changed_signals(
        setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup

    def bump(s: dict[str, np.ndarray]) -> None:
        b = 0.1 * np.exp(-(((s["time"] - 7.0) / 0.3) ** 2))  # 10 cm bump at 7 s
        s["e_y"] = s["e_y"] + b
        s["T_assist"] = s["T_assist"] - 10 * b  # 1 N·m

    _edit(results, bump)
    capsys.readouterr()
    assert regress.main([str(results), "--baselines", str(bases)]) == 1
    out = capsys.readouterr().out
    fails = [ln.split()[1] for ln in out.splitlines() if ln.startswith("  FAIL")]
    assert fails == ["e_y", "T_assist"]
    assert f"regress: FAIL, deviating signals: {STEM}: e_y, T_assist" in out
    line = next(ln for ln in out.splitlines() if ln.startswith("  FAIL  e_y"))
    assert "at t = 7.00 s" in line


def test_small_time_shift_is_inside_the_time_tolerance(setup: tuple[Path, Path]) -> None:
    results, bases = setup
    tol = load_tolerances(bases / "tolerances.toml")

    def shift(dt: float):
        def f(s: dict[str, np.ndarray]) -> None:
            for k in ("e_y", "LoSA", "T_driver"):
                s[k] = np.interp(s["time"] - dt, s["time"], s[k])
        return f

    _edit(results, shift(0.8 * tol.signals["LoSA"].time))
    assert regress.main([str(results), "--baselines", str(bases)]) == 0
    _edit(results, shift(0.5))  # 0.5 s late: LoSA's ramp is far outside
    assert regress.main([str(results), "--baselines", str(bases)]) == 1


def test_cut_short_run_fails(setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
                             ) -> None:
    results, bases = setup
    csv = results / STEM / "timeseries.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[: len(lines) // 2]) + "\n")
    capsys.readouterr()
    assert regress.main([str(results), "--baselines", str(bases)]) == 1
    assert "run cut short?" in capsys.readouterr().out


def test_baseline_with_other_columns_is_a_clear_error(
        setup: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup
    p = bases / f"{STEM}.csv"
    s = read_timeseries(p)
    s["extra_signal"] = s["e_y"]
    del s["omega"]
    write_timeseries(p, s)
    capsys.readouterr()
    assert cli.main(["regress", str(results), "--baselines", str(bases)]) == 2
    err = capsys.readouterr().err
    assert str(p) in err and "extra column(s) extra_signal" in err
    assert "missing column(s) omega" in err and "scmil baseline update" in err


def test_missing_baseline_or_results(setup: tuple[Path, Path], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup
    (bases / f"{STEM}.csv").unlink()
    assert cli.main(["regress", str(results), "--baselines", str(bases)]) == 2
    assert f"no baseline for scenario '{STEM}'" in capsys.readouterr().err
    assert cli.main(["regress", str(tmp_path / "nothing"), "--baselines", str(bases)]) == 2
    assert "results folder not found" in capsys.readouterr().err


def test_signal_missing_from_results(setup: tuple[Path, Path],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup
    _edit(results, lambda s: s.pop("theta"))
    capsys.readouterr()
    assert regress.main([str(results), "--baselines", str(bases)]) == 1
    assert "FAIL  theta            signal not in the results" in capsys.readouterr().out
    # and the baseline cannot be rewritten from such a result
    assert cli.main(["baseline", "update", str(results), "--baselines", str(bases)]) == 2
    assert "signal(s) theta named in tolerances.toml" in capsys.readouterr().err


def test_baseline_update_prints_what_changed(setup: tuple[Path, Path],
                                             capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup
    _edit(results, lambda s: s.update(e_y=s["e_y"] + 0.2))
    capsys.readouterr()
    assert baseline.main([str(results), "--baselines", str(bases)]) == 0
    out = capsys.readouterr().out
    assert "e_y              max |Δ| 0.2 m (OUTSIDE the old tube)" in out
    assert "vx               unchanged" in out
    assert regress.main([str(results), "--baselines", str(bases)]) == 0  # new reference


def test_tube_agrees_with_fmpy_validate_signal() -> None:
    """Second implementation: FMPy's csv-compare band gives the same outliers when its
    parameters are set to the same tube (band width = rel * range, window = 2 * time)."""
    s = synth_series(duration=12.0, rate=100.0)
    t_ref, y_ref = s["time"][::5].copy(), s["e_y"][::5].copy()  # 20 Hz baseline
    t = s["time"]
    rng = np.random.default_rng(1)
    y = s["e_y"] + 0.08 * np.sin(3 * t) + 0.01 * rng.standard_normal(t.size)
    n = 961  # 12.5 ms grid on 12 s (time / 4)
    dx = 9  # window of 9 samples = ±0.05 s
    tol = Tolerance(abs=0.0, rel=0.02, time=0.05)
    _, lo_f, hi_f, out_f = validate_signal(t, y, t_ref.copy(), y_ref, num=n, dx=dx, dy=0.02)
    t_band, lo, hi = tube(t_ref, y_ref, tol)
    assert len(t_band) == n
    np.testing.assert_allclose(lo, lo_f, atol=1e-12)
    np.testing.assert_allclose(hi, hi_f, atol=1e-12)
    v = compare_signal("s", "e_y", t, y, t_ref, y_ref, tol)
    # FMPy ignores the two end samples; count the same interior outliers
    assert 0 < int(out_f.sum()) <= v.n_outside <= int(out_f.sum()) + 2


@pytest.mark.parametrize(("body", "message"), [
    ('rate_hz = 20\n[signals.a]\nabs = 1\nrel = 0\n', "signals.a: missing 'time'"),
    ('rate_hz = 0\n[signals.a]\nabs = 1\nrel = 0\ntime = 0\n', "rate_hz: must be > 0"),
    ('rate_hz = 20\n[signals.a]\nabs = 0\nrel = 0\ntime = 0\n', "tube of zero width"),
    ('rate_hz = 20\n[signals.a]\nabs = 1\nrel = 0\ntime = 0\nwidth = 2\n',
     "signals.a: unknown key(s) width"),
    ('rate_hz = 20\n', "no [signals.NAME] tables"),
])
def test_malformed_tolerances(tmp_path: Path, body: str, message: str) -> None:
    p = tmp_path / "tol.toml"
    p.write_text(body)
    with pytest.raises(regress.RegressError, match=None) as info:
        load_tolerances(p)
    assert message in str(info.value) and str(p) in str(info.value)


def test_scenario_folder_without_timeseries(setup: tuple[Path, Path],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    results, bases = setup
    (results / STEM / "timeseries.csv").unlink()
    assert cli.main(["regress", str(results), "--baselines", str(bases)]) == 2
    assert f"{STEM}: missing timeseries.csv" in capsys.readouterr().err


def test_regress_junit_output_validates(setup: tuple[Path, Path], tmp_path: Path) -> None:
    from reports.junit import validate_junit

    results, bases = setup
    _edit(results, lambda s: s.update(e_y=s["e_y"] + 0.2))
    junit = tmp_path / "regress.xml"
    assert regress.main([str(results), "--baselines", str(bases), "--junit", str(junit)]) == 1
    validate_junit(junit)
    text = junit.read_text(encoding="utf-8")
    assert text.count("<failure") == 1 and 'name="e_y"' in text
