"""``scmil baseline update RESULTS_DIR``: rewrite the regression baselines on purpose.

For every scenario of the results folder, samples the signals named in ``tolerances.toml`` at its
``rate_hz`` and writes ``<baselines>/<stem>.csv``, printing per signal how far the new baseline
moved from the old one (max |Δ| and whether that was inside the old tube), so the commit that
changes a baseline says how much it changed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from harness.inputs import finite_signals
from harness.outputs import atomic_path
from reports.regress import (
    REPO_BASELINES,
    RegressError,
    Tolerances,
    add_input_arguments,
    baseline_path,
    compare_signal,
    downsample,
    incomplete_reason,
    load_tolerances,
    read_baseline,
)
from reports.results import scenario_folders
from reports.timeseries import Series, read_timeseries, write_timeseries


def _downsample(result: Series, tols: Tolerances, source: Path) -> Series:
    missing = [s for s in tols.signals if s not in result]
    if missing:
        raise RegressError(f"{source}: signal(s) {', '.join(missing)} named in "
                           f"{tols.path.name} are not in the results")
    # a baseline is a reference: no NaN at all, inf only where a clip handles it (ttc_left)
    finite_signals(result, str(source), RegressError, names=list(tols.signals),
                   allow_inf=[n for n, t in tols.signals.items() if t.clip is not None])
    return downsample(result, tols)


def _check_completed(folder: Path) -> None:
    """A baseline is only made from a run that completed (run.json says so; the rule of
    ``scmil regress``, :func:`reports.regress.incomplete_reason`)."""
    reason = incomplete_reason(folder)
    if reason is not None:
        raise RegressError(f"the run of scenario {folder.name!r} did not complete ({reason}); "
                           "a baseline is only made from a complete run",
                           where=f"{folder / 'run.json'}: completed")


def update(results_dir: str | Path, baselines: str | Path = REPO_BASELINES,
           tolerances: str | Path | None = None) -> list[str]:
    """Write the baselines; returns the printed lines (what changed)."""
    from harness.outputs import prepare_out_dir

    baselines = Path(baselines)
    tols = load_tolerances(tolerances or baselines / "tolerances.toml")
    prepare_out_dir(baselines, "--baselines")
    lines = []
    news = {}
    for folder in scenario_folders(results_dir):  # every input checked before any write
        _check_completed(folder)
        csv = folder / "timeseries.csv"
        news[folder] = _downsample(read_timeseries(csv), tols, csv)
    for folder, new in news.items():
        path = baseline_path(baselines, folder.name)
        if path.is_file():
            try:
                old = read_baseline(path, tols)
            except RegressError:
                old = None
                lines.append(f"{folder.name}: old baseline had other columns; replaced")
            if old is not None:
                lines.append(f"{folder.name}: {path}")
                for name, tol in tols.signals.items():
                    n = min(len(old["time"]), len(new["time"]))
                    same_grid = np.allclose(old["time"][:n], new["time"][:n])
                    v = compare_signal(folder.name, name, new["time"], new[name], old["time"],
                                       old[name], tol)
                    if v.reason:
                        lines.append(f"  {name:<16} {v.reason}")
                        continue
                    moved = "unchanged" if v.max_deviation == 0 and same_grid else (
                        f"max |Δ| {v.max_deviation:.3g}{' ' + tol.unit if tol.unit else ''}"
                        f" ({'inside' if v.passed else 'OUTSIDE'} the old tube)")
                    lines.append(f"  {name:<16} {moved}")
        else:
            lines.append(f"{folder.name}: new baseline {path}")
        with atomic_path(path) as tmp:
            write_timeseries(tmp, new, digits=7)
        lines.append(f"  wrote {len(new['time'])} rows x {len(tols.signals)} signals at "
                     f"{tols.rate_hz:g} Hz")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="scmil baseline update",
                                 description=__doc__.splitlines()[0])
    add_input_arguments(ap)
    args = ap.parse_args(argv)
    lines = update(args.results, args.baselines, args.tolerances)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
