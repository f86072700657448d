"""Communication-step convergence of the coupled plant co-simulation and of the closed loop."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from harness.validation.common import (
    NotAvailable,
    check_row,
    error_row,
    na_row,
    plant_cosim,
    scenario_series,
)
from reports.html import Image, Row, Section

#: co-simulation with zero-order-hold coupling converges with order 1 in the communication step.
CONV_MIN_ORDER = 0.8


#: at the plant's default 1 ms step the coupling error on y must stay well below what the
#: regression tubes allow (1 cm on e_y / y).
CONV_MAX_ERROR_1MS = 1e-3  # m


def check_convergence(paths: Mapping[str, Path], workdir: Path, scenario: Path | None = None,
                      duration: float | None = None) -> Section:
    rows: list[Row] = []
    curves: list[tuple[str, list[float], list[float]]] = []
    trace: list[tuple[str, str]] = []
    # 1. the coupled plant alone, a wide range of steps
    text_order = ("Plant co-simulation (Vehicle + Steering) converges with the communication "
                  "step: observed order of the error in y (8 → 1 ms, against 0.25 ms)")
    text_err = "Plant co-simulation: error on y at the default 1 ms step (against 0.25 ms)"
    try:
        if not {"Vehicle", "Steering"} <= set(paths):
            raise NotAvailable("plant FMUs not built")
        steps = [8e-3, 4e-3, 2e-3, 1e-3]
        ref = plant_cosim(paths, 2.5e-4, 4.0)
        errors = []
        for h in steps:
            run = plant_cosim(paths, h, 4.0)
            idx = np.rint(run["time"] / 2.5e-4).astype(int)
            errors.append(float(np.max(np.abs(run["y"] - ref["y"][idx]))))
        orders = [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]
        rows += [check_row("CONV-ORDER", text_order, min(orders), CONV_MIN_ORDER, op=">=",
                      evidence="orders " + ", ".join(f"{o:.2f}" for o in orders)),
                 check_row("CONV-ERROR-1MS", text_err, errors[-1], CONV_MAX_ERROR_1MS, unit="m")]
        curves.append(("plant co-simulation: max |y(h) − y(0.25 ms)|", steps, errors))
        trace += [(f"plant, h = {h * 1e3:g} ms", f"{e:.3g} m")
                  for h, e in zip(steps, errors, strict=True)]
    except NotAvailable as exc:
        rows += [na_row("CONV-ORDER", text_order, str(exc)), na_row("CONV-ERROR-1MS", text_err,
                                                               str(exc))]
    except Exception as exc:
        rows += [error_row("CONV-ORDER", text_order, exc),
                 error_row("CONV-ERROR-1MS", text_err, exc)]
    # 2. the closed loop: only the plant's step changes (controller, driver keep theirs)
    name = scenario.stem if scenario else "scenario"
    text_lorder = (f"Closed loop ({name}): observed order of the error in e_y with the plant "
                   "step (2 → 0.5 ms, against 0.25 ms)")
    text_lerr = (f"Closed loop ({name}): error on e_y at the 1 ms plant step, at most a tenth "
                 "of the regression tube (1 cm)")
    try:
        if scenario is None:
            raise NotAvailable("no scenario given")
        steps = [2e-3, 1e-3, 5e-4]
        ref = scenario_series(scenario, paths, duration, plant_step=2.5e-4)
        errors = []
        for h in steps:
            run = scenario_series(scenario, paths, duration, plant_step=h)
            if run["time"].shape != ref["time"].shape:
                raise AssertionError("runs recorded different time grids")
            errors.append(float(np.max(np.abs(run["e_y"] - ref["e_y"]))))
        orders = [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]
        rows += [check_row("CONV-LOOP-ORDER", text_lorder, min(orders), CONV_MIN_ORDER, op=">=",
                      evidence="orders " + ", ".join(f"{o:.2f}" for o in orders)),
                 check_row("CONV-LOOP-1MS", text_lerr, errors[1], CONV_MAX_ERROR_1MS, unit="m")]
        curves.append((f"closed loop {name}: max |e_y(h) − e_y(0.25 ms)|", steps, errors))
        trace += [(f"closed loop, plant h = {h * 1e3:g} ms", f"{e:.3g} m")
                  for h, e in zip(steps, errors, strict=True)]
    except NotAvailable as exc:
        rows += [na_row("CONV-LOOP-ORDER", text_lorder, str(exc)),
                 na_row("CONV-LOOP-1MS", text_lerr, str(exc))]
    except Exception as exc:
        rows += [error_row("CONV-LOOP-ORDER", text_lorder, exc),
                 error_row("CONV-LOOP-1MS", text_lerr, exc)]
    images = []
    if curves:
        from reports.figures import plot_convergence

        plot_convergence(workdir / "conv.png", curves)
        images.append(Image.from_png(workdir / "conv.png", "Error against the step"))
    return Section(anchor="convergence", title="Communication-step convergence", rows=rows,
                   images=images, trace=[("Errors", trace)] if trace else [],
                   description="Zero-order-hold coupling (the master's Jacobi stepping) "
                               "converges with order 1. Plant alone: a 0.5 Hz driver-torque "
                               "slalom; closed loop: only the plant's step changes.")
