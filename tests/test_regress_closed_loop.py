"""Closed-loop regression on real runs: the unchanged toolchain reproduces the committed
baselines, and a deliberate model change (steering damping +30 %) fails on exactly the signals
it moves out of their tubes, naming them (measured in the test, not assumed).

When a model, controller or scenario change is intended, rewrite the baselines on purpose:
``scmil run <the three overtaking scenarios> --out results && scmil baseline update results``.
"""

from __future__ import annotations

import contextlib
import io
import shutil
from pathlib import Path

import numpy as np
import pytest

from harness.commands import run
from reports import baseline, regress
from reports.regress import REPO_BASELINES, downsample, load_tolerances
from reports.timeseries import read_timeseries

REPO = Path(__file__).resolve().parents[1]
STEMS = ("overtake_high_risk", "overtake_low_risk", "overtake_return")


def _run(scenarios: list[Path], out: Path) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        run.main([*map(str, scenarios), "--out", str(out), "--no-progress", "--no-figure"])
    for p in scenarios:
        assert (out / p.stem / "timeseries.csv").is_file(), f"no results for {p.stem}"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(unchanged results, results with steering damping B x 1.3) of the three scenarios."""
    root = tmp_path_factory.mktemp("closed_loop")
    scenarios = [REPO / "harness" / "scenario" / "scenarios" / f"{s}.toml" for s in STEMS]
    _run(scenarios, root / "nominal")
    damped_dir = root / "damped_scenarios"
    damped_dir.mkdir()
    damped = []
    for p in scenarios:
        text = p.read_text(encoding="utf-8")
        assert "[plant.Steering]" not in text  # the override below would clash
        q = damped_dir / p.name  # same stem: compared with the same baseline
        q.write_text(text + "\n[plant.Steering]\nB = { scale = 1.3 }\n", encoding="utf-8")
        damped.append(q)
    _run(damped, root / "damped")
    return root / "nominal", root / "damped"


def _regress(results: Path, baselines: Path = REPO_BASELINES) -> tuple[int, str]:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = regress.main([str(results), "--baselines", str(baselines)])
    return code, buf.getvalue()


def test_unchanged_toolchain_passes(runs: tuple[Path, Path]) -> None:
    code, out = _regress(runs[0])
    assert code == 0, "closed loop deviates from tests/baselines (intended? then run "\
        "'scmil baseline update'):\n" + "\n".join(
            ln for ln in out.splitlines() if "FAIL" in ln)
    assert "regress: PASS" in out


def _beyond_band(t: np.ndarray, y_ref: np.ndarray, y: np.ndarray, time_tol: float
                 ) -> np.ndarray:
    """Per sample, how far ``y`` lies outside [min, max] of the baseline ``y_ref`` (linear
    between its samples) over [t - time_tol, t + time_tol]: the tube's time slack without its
    vertical width. Written from the definition in tolerances.toml, apart from
    reports.regress.tube (a grid and rank filters), so that the two check each other."""
    out = np.empty(t.size)
    for i, ti in enumerate(t):
        lo, hi = max(ti - time_tol, t[0]), min(ti + time_tol, t[-1])
        ref = np.interp(np.concatenate(([lo, hi], t[(t >= lo) & (t <= hi)])), t, y_ref)
        out[i] = max(ref.min() - y[i], y[i] - ref.max(), 0.0)
    return out


def _regress_lines(out: str, stem: str, names: list[str]) -> dict[str, str]:
    """``{signal: "PASS" | "FAIL"}`` of one scenario in ``scmil regress``'s printout."""
    block = out.split(f"{stem}:", 1)[1].split("\n\n")[0].splitlines()[1:1 + len(names)]
    got = {ln.split()[1]: ln.split()[0] for ln in block}
    assert sorted(got) == sorted(names), block
    return got


def _named(last_line: str) -> dict[str, set[str]]:
    """``{stem: signals}`` of regress's last line ``regress: FAIL, deviating signals: ...``."""
    head = "regress: FAIL, deviating signals: "
    assert last_line.startswith(head), last_line
    parts = (p.split(": ", 1) for p in last_line.removeprefix(head).split("; "))
    return {stem: set(sig.split(", ")) for stem, sig in parts}


def test_damping_change_fails_on_the_signals_it_moves(runs: tuple[Path, Path],
                                                      tmp_path: Path) -> None:
    """Steering damping B x 1.3: every signal the change moves out of its tube by more than
    the tube's width fails, by name; every signal it moves by less than half the width passes.
    How far a signal moved is measured here from the two time series (``_beyond_band``), not
    taken from regress.

    Measured (this loop, moved beyond the baseline's +-0.01 s band / tube width; in brackets
    the plain pointwise |difference| / width, which ignores the time slack):
    S1 LoHA 3.15 (3.15); S3 LoSA 2.22 (2.84); all others <= 0.50, e.g. omega 0.39 / 0.42 / 0.26
    (1.08 / 2.72 / 1.85: omega swings fast, so the +-0.01 s time tolerance covers its move),
    theta <= 0.29 (0.73), vy <= 0.06 (1.2 % of its swing), vx and ttc_left <= 0.01.
    So the change shows where it crosses an arbitration threshold (LoHA in S1, LoSA in S3);
    the lateral and steering signals move by 0.5-2.7 % of their swing, inside their tubes."""
    nominal, damped = runs
    # baselines of this very toolchain, so the test measures the damping change alone (the
    # committed baselines are checked by test_unchanged_toolchain_passes)
    bases = tmp_path / "baselines"
    bases.mkdir()
    shutil.copy(REPO_BASELINES / "tolerances.toml", bases / "tolerances.toml")
    with contextlib.redirect_stdout(io.StringIO()):
        assert baseline.main([str(nominal), "--baselines", str(bases)]) == 0
    assert _regress(nominal, bases)[0] == 0
    code, out = _regress(damped, bases)
    tols = load_tolerances(REPO_BASELINES / "tolerances.toml")
    assert code == 1, out
    named = _named(out.splitlines()[-1])
    moved_out: list[str] = []  # stem.signal moved beyond its tube
    for stem in STEMS:
        verdict = _regress_lines(out, stem, list(tols.signals))
        a = downsample(read_timeseries(nominal / stem / "timeseries.csv"), tols)
        b = downsample(read_timeseries(damped / stem / "timeseries.csv"), tols)
        base = read_timeseries(bases / f"{stem}.csv")
        t = np.asarray(base["time"], dtype=float)
        assert np.array_equal(t, a["time"]) and np.array_equal(t, b["time"])
        for name, tol in tols.signals.items():
            ya, yb = np.asarray(a[name], dtype=float), np.asarray(b[name], dtype=float)
            ref = np.asarray(base[name], dtype=float)
            if tol.clip is not None:
                ya, yb, ref = (np.clip(y, *tol.clip) for y in (ya, yb, ref))
            # the baseline is the nominal run, written to 7 significant digits
            np.testing.assert_allclose(ref, ya, rtol=1e-6, atol=1e-9 * tol.width(ref))
            width = tol.width(ref)
            beyond = float(_beyond_band(t, ref, yb, tol.time).max()) / width
            pointwise = float(np.max(np.abs(yb - ref))) / width
            unit = f" {tol.unit}" if tol.unit else ""
            what = (f"{stem}.{name} moved {beyond:.3g} tube widths beyond its band "
                    f"({pointwise:.3g} pointwise, width {width:.3g}{unit})")
            if beyond > 1.01:  # 1 %: float rounding of the two tube computations
                moved_out.append(f"{stem}.{name}")
                assert verdict[name] == "FAIL", f"regress is blind: {what}, but PASS"
                assert name in named.get(stem, set()), f"{what}, not named: {named}"
            elif beyond < 0.5:
                assert verdict[name] == "PASS", f"{what}, but FAIL"
    # the change must stay detectable at all, or the tolerances' claim (tolerances.toml:
    # "must fail on a physically meaningful model change") no longer holds
    assert moved_out, "steering damping +30 % moves no signal out of its tube: widen the " \
        "change or narrow the tubes (tests/baselines/tolerances.toml)"
