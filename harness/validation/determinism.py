"""Determinism: the same run twice gives bit-identical results (plant co-simulation and a
closed-loop scenario), computing-time columns excluded."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from harness.validation.common import (
    WALL_CLOCK,
    NotAvailable,
    check_row,
    error_row,
    na_row,
    plant_cosim,
    scenario_series,
)
from reports.html import Section


def _identical(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> tuple[float, int]:
    """(max |a − b| over the common columns but wall-clock ones, columns compared); a NaN in
    one run only, or a different length, counts as an infinite difference."""
    cols = [c for c in a if c in b and not WALL_CLOCK.match(c)]
    worst = 0.0
    for c in cols:
        x, y = np.asarray(a[c], float), np.asarray(b[c], float)
        if x.shape != y.shape:
            return math.inf, len(cols)
        same = (x == y) | (np.isnan(x) & np.isnan(y))
        if not same.all():
            diff = np.abs(x[~same] - y[~same])
            worst = max(worst, float(np.max(np.where(np.isnan(diff), np.inf, diff))))
    return worst, len(cols)


def check_determinism(paths: Mapping[str, Path], scenario: Path | None,
                      duration: float | None) -> Section:
    rows = []
    text = "Plant co-simulation (Vehicle + Steering, 4 s) run twice: bit-identical"
    try:
        if not {"Vehicle", "Steering"} <= set(paths):
            raise NotAvailable("plant FMUs not built")
        a = plant_cosim(paths, 1e-3, 4.0)
        b = plant_cosim(paths, 1e-3, 4.0)
        dev, ncol = _identical(a, b)
        rows.append(check_row("DET-PLANT", text, dev, 0.0,
                         evidence=f"max |run1 − run2| over {ncol} columns"))
    except NotAvailable as exc:
        rows.append(na_row("DET-PLANT", text, str(exc)))
    except Exception as exc:
        rows.append(error_row("DET-PLANT", text, exc))
    name = scenario.stem if scenario else "scenario"
    text = (f"Closed-loop scenario {name} run twice (fresh FMU instances): bit-identical "
            "time series")
    try:
        if scenario is None:
            raise NotAvailable("no scenario given")
        a = scenario_series(scenario, paths, duration)
        b = scenario_series(scenario, paths, duration)
        dev, ncol = _identical(a, b)
        rows.append(check_row("DET-SCENARIO", text, dev, 0.0,
                         evidence=f"max |run1 − run2| over {ncol} columns, "
                                  f"{len(a['time'])} rows (computing-time columns "
                                  f"{', '.join(c for c in a if WALL_CLOCK.match(c))} "
                                  "excluded)"))
    except NotAvailable as exc:
        rows.append(na_row("DET-SCENARIO", text, str(exc)))
    except Exception as exc:
        rows.append(error_row("DET-SCENARIO", text, exc))
    return Section(anchor="determinism", title="Determinism", rows=rows,
                   description="The same inputs must give the same results, bit for bit, so "
                               "that regression tolerances measure model changes, not noise.")
