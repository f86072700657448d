"""Closed-loop regression on real runs: the unchanged toolchain reproduces the committed
baselines, and a deliberate model change (steering damping +30 %) fails on the affected signals
only, naming them.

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


def test_damping_change_fails_on_the_affected_signals_only(runs: tuple[Path, Path],
                                                          tmp_path: Path) -> None:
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
    assert code == 1
    tols = load_tolerances(REPO_BASELINES / "tolerances.toml")
    failed: dict[str, set[str]] = {s: set() for s in STEMS}
    for stem in STEMS:
        block = out.split(f"{stem}:", 1)[1].split("\n\n")[0]
        for line in block.splitlines()[1:1 + len(tols.signals)]:
            if line.startswith("  FAIL"):
                failed[stem].add(line.split()[1])
    # the change shows where it crosses an arbitration threshold (measured: LoHA in S1, LoSA in
    # S3); omega itself stays in its tube: in S1 the LoHA haptic damping (B_loha, 3.5 N m s/rad
    # at LoHA = 1) dwarfs the column's 0.4 -> 0.52, in S2/S3 the driver's arm damping does
    assert failed["overtake_high_risk"] or failed["overtake_return"]
    named = out.splitlines()[-1]
    assert named.startswith("regress: FAIL, deviating signals:")
    for stem, sig in failed.items():
        for s in sig:
            assert s in named
        # "only": a signal that the change moved by less than half its tube's vertical width
        # (plain pointwise difference, no time slack) must pass; vx and ttc_left are not
        # affected by steering damping at all.
        a = downsample(read_timeseries(nominal / stem / "timeseries.csv"), tols)
        b = downsample(read_timeseries(damped / stem / "timeseries.csv"), tols)
        base = read_timeseries(bases / f"{stem}.csv")
        for name, tol in tols.signals.items():
            ya, yb = np.asarray(a[name]), np.asarray(b[name])
            if tol.clip is not None:
                ya, yb = np.clip(ya, *tol.clip), np.clip(yb, *tol.clip)
            moved = float(np.max(np.abs(ya - yb)))
            ref = np.clip(base[name], *tol.clip) if tol.clip else base[name]
            if moved < 0.5 * tol.width(ref):
                assert name not in sig, f"{stem}.{name} moved {moved:.3g} but failed"
        assert "vx" not in sig and "ttc_left" not in sig
