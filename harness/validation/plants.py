"""Plant FMUs versus independent reference solutions (:mod:`.reference_models`: the documented
equations integrated by scipy, or solved in closed form)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from harness.validation import reference_models as refm
from harness.validation.common import (
    NotAvailable,
    check_row,
    error_row,
    na_row,
    overlay_plot,
    rel_error,
    run_fmu,
)
from reports.html import Image, Row, Section

# Tolerances, with why:
#: plant FMU vs reference, max |error| / max(range, floor): the FMUs integrate with RK4 at
#: h_int = 0.5 ms; the fastest plant time constants are ~50 ms (yaw/lateral at 20-30 m/s,
#: column J/B = 125 ms), so the RK4 global error is ~(h/tau)^4 ~ 1e-8 of the signal's swing.
#: 1e-6 leaves a margin of 100 while any wrong coefficient or sign shows as >= 1e-3.
PLANT_REL_TOL = 1e-6


VEHICLE_CASES = {
    # id: (text, parameters, x0, schedule, t_end)
    "PLANT-VEH-STEP": (
        "Vehicle: step steer 0.02 rad at 20 m/s (linear tyre range) vs DOP853 reference",
        {}, {"vx": 20.0},
        [(0.0, {"delta": 0.0, "Fx": 500.0}), (0.5, {"delta": 0.02, "Fx": 500.0})], 5.0),
    "PLANT-VEH-LIMIT": (
        "Vehicle: steer 0.08 rad at 25 m/s on μ = 0.6 with braking (tyres saturated) vs "
        "DOP853 reference",
        {"mu": 0.6}, {"vx": 25.0},
        [(0.0, {"delta": 0.0, "Fx": 0.0}), (0.3, {"delta": 0.08, "Fx": -3000.0}),
         (2.5, {"delta": -0.03, "Fx": -3000.0})], 4.0),
    "PLANT-VEH-BRAKE": (
        "Vehicle: full braking (-12 kN, beyond μ m g) while steering on μ = 0.3 vs DOP853 "
        "reference",
        {"mu": 0.3}, {"vx": 20.0},
        [(0.0, {"delta": 0.01, "Fx": 0.0}), (0.5, {"delta": 0.01, "Fx": -12000.0})], 3.0),
}


VEHICLE_SIGNALS = {"x": 1.0, "y": 0.1, "psi": 0.01, "vx": 0.1, "vy": 0.01, "r": 0.01,
                   "ay": 0.1, "Fyf": 10.0}


def check_plants(paths: Mapping[str, Path], workdir: Path) -> Section:
    rows: list[Row] = []
    images: list[Image] = []
    h = 1e-3
    for rid, (text, params, x0, schedule, t_end) in VEHICLE_CASES.items():
        try:
            if "Vehicle" not in paths:
                raise NotAvailable("Vehicle.fmu not built")
            fmu_params = {**params, **{f"{k}0": v for k, v in x0.items()}}
            fmu = run_fmu(paths["Vehicle"], fmu_params, schedule, t_end, h,
                          list(VEHICLE_SIGNALS))
            ref = refm.vehicle_reference(fmu["time"], schedule, x0, params)
            err, which = rel_error(fmu, ref, VEHICLE_SIGNALS)
            # the plot before the row: its time is this check's (common.timed)
            images.append(Image.from_png(overlay_plot(
                workdir / f"{rid}.png", text, fmu["time"], fmu, ref, ["y", "r", "ay", "Fyf"]),
                f"{rid}: FMU (dashed) over the reference"))
            rows.append(check_row(rid, text, err, PLANT_REL_TOL,
                                  evidence=f"max |FMU − ref| / range, worst signal {which}"))
        except NotAvailable as exc:
            rows.append(na_row(rid, text, str(exc)))
        except Exception as exc:
            rows.append(error_row(rid, text, exc))

    # Steering: a linear case against the closed form, a nonlinear one against DOP853
    text_lin = ("Steering: 2 N·m driver torque step, no friction, vs closed form "
                "ω = T/B (1 − e^(−tB/J))")
    text_nl = ("Steering: saturated assist (20 → 15 N·m), aligning torque, Coulomb friction "
               "vs DOP853 reference")
    sig = {"theta": 0.01, "omega": 0.01, "delta": 0.001}
    for rid, text in (("PLANT-STE-STEP", text_lin), ("PLANT-STE-NONLIN", text_nl)):
        try:
            if "Steering" not in paths:
                raise NotAvailable("Steering.fmu not built")
            if rid == "PLANT-STE-STEP":
                zero = {"T_driver": 0.0, "T_assist": 0.0, "Fyf": 0.0}
                schedule = [(0.0, zero), (0.1, {**zero, "T_driver": 2.0})]
                params: dict[str, float] = {"T_fric": 0.0}
                fmu = run_fmu(paths["Steering"], params, schedule, 1.5, h, list(sig))
                ref = refm.steering_closed_form(fmu["time"], 0.1, 2.0)
            else:
                schedule = [(0.0, {"T_driver": 0.0, "T_assist": 0.0, "Fyf": 0.0}),
                            (0.1, {"T_driver": -14.0, "T_assist": 20.0, "Fyf": 1500.0}),
                            (0.8, {"T_driver": 2.0, "T_assist": -4.0, "Fyf": -500.0})]
                params = {"T_fric": 0.3}
                outs = [*sig, "T_assist_applied"]
                fmu = run_fmu(paths["Steering"], params, schedule, 2.0, h, outs)
                ref = refm.steering_reference(fmu["time"], schedule, params=params)
                if np.max(np.abs(ref["theta"])) >= refm.STEERING["theta_max"]:
                    raise AssertionError("test case reaches the end stop (not in the reference)")
                sat = float(np.max(fmu["T_assist_applied"]))
                if sat != refm.STEERING["T_assist_max"]:
                    raise AssertionError(f"assist not saturated at 15 N·m (max {sat})")
            err, which = rel_error(fmu, ref, sig)
            images.append(Image.from_png(overlay_plot(
                workdir / f"{rid}.png", text.split(" vs ")[0].rstrip(", "), fmu["time"], fmu, ref,
                ["theta", "omega"]), f"{rid}: FMU (dashed) over the reference"))
            rows.append(check_row(rid, text, err, PLANT_REL_TOL,
                                  evidence=f"max |FMU − ref| / range, worst signal {which}"))
        except NotAvailable as exc:
            rows.append(na_row(rid, text, str(exc)))
        except Exception as exc:
            rows.append(error_row(rid, text, exc))
    return Section(anchor="plants", title="Plant FMUs vs independent references", rows=rows,
                   images=images,
                   description="FMUs driven directly through FMPy at a 1 ms communication step "
                               "with piecewise-constant inputs; references from "
                               "harness/reference_models.py (equations re-implemented in "
                               "Python, scipy DOP853 at rtol 1e-11, or closed form). Measured: "
                               "max |FMU − reference| / signal range, over all states and "
                               "outputs.")
