"""``scmil validate [--out DIR]``: the toolchain validation report.

Checks, each with a verdict (same report style as ``scmil report``):

- environment: Python, the packages against the project's minimum versions, the C compiler;
- FMPy validation (``fmpy.validation.validate_fmu``) of every FMU the project builds;
- plant FMUs versus independent reference solutions (harness/reference_models.py: the documented
  equations integrated by scipy, or solved in closed form);
- the SharedController FMU versus its Python reference (controller.reference) on the same inputs;
- determinism: the same run twice gives bit-identical results (plant co-simulation and a
  closed-loop scenario);
- communication-step convergence of the coupled plant co-simulation.

A check whose prerequisite is missing (a part not built yet) is reported ``n/a`` with the
reason, never silently skipped. Writes ``validation.html``, ``validation.xml`` (JUnit) and
``validation.json`` into ``--out`` (default ``results/validation``) and prints where they are;
exit status 1 when a check fails or is not available, 0 when all pass.
"""

from __future__ import annotations

import contextlib
import json
import math
import platform
import re
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from importlib import metadata
from pathlib import Path

import numpy as np

from harness.validation import reference_models as refm
from reports.html import Image, Row, Section, render_html, write_html
from reports.junit import Case, Suite, write_junit

REPO = Path(__file__).resolve().parents[2]
DEFAULT_OUT = REPO / "results" / "validation"
DETERMINISM_SCENARIO = REPO / "harness" / "scenario" / "scenarios" / "overtake_high_risk.toml"

# Tolerances, with why:
#: plant FMU vs reference, max |error| / max(range, floor): the FMUs integrate with RK4 at
#: h_int = 0.5 ms; the fastest plant time constants are ~50 ms (yaw/lateral at 20-30 m/s,
#: column J/B = 125 ms), so the RK4 global error is ~(h/tau)^4 ~ 1e-8 of the signal's swing.
#: 1e-6 leaves a margin of 100 while any wrong coefficient or sign shows as >= 1e-3.
PLANT_REL_TOL = 1e-6
#: controller FMU vs Python reference: the same CasADi expression graphs, once generated C,
#: once CasADi's virtual machine; only rounding differs (1e-15 relative), amplified at most by
#: the QP's conditioning. 1e-6 N·m is a millionth of the actuator range; LoHA/LoSA in [0, 1].
CTRL_ABS_TOL = {"T_assist": 1e-6, "T_mpc": 1e-6, "T_loha": 1e-6, "LoHA": 1e-8, "LoSA": 1e-8,
                "theta_ref": 1e-8, "mpc_status": 0.0, "mpc_iterations": 0.0}
#: co-simulation with zero-order-hold coupling converges with order 1 in the communication step.
CONV_MIN_ORDER = 0.8
#: at the plant's default 1 ms step the coupling error on y must stay well below what the
#: regression tubes allow (1 cm on e_y / y).
CONV_MAX_ERROR_1MS = 1e-3  # m


class NotAvailable(Exception):
    """A prerequisite of a check is missing (reported as n/a with the reason)."""


def _fmt(x: float) -> str:
    if x == 0:
        return "0"
    if not math.isfinite(x):
        return str(x)
    return f"{x:.3g}"


def _row(rid: str, text: str, value: float, limit: float, op: str = "<=", unit: str = "",
         evidence: str = "") -> Row:
    ok = {"<=": value <= limit, ">=": value >= limit}[op] if math.isfinite(value) else False
    u = f" {unit}" if unit else ""
    sym = {"<=": "≤", ">=": "≥"}[op]
    return Row(id=rid, text=text, measured=f"{_fmt(value)}{u}", limit=f"{sym} {_fmt(limit)}{u}",
               status="pass" if ok else "fail",
               reason="" if ok else f"measured {_fmt(value)}, required {sym} {_fmt(limit)}",
               evidence=evidence)


def _na(rid: str, text: str, why: str) -> Row:
    return Row(id=rid, text=text, measured="—", limit="—", status="n/a",
               reason=f"not available: {why}")


def _error(rid: str, text: str, exc: BaseException) -> Row:
    return Row(id=rid, text=text, measured="—", limit="—", status="fail",
               reason=f"{type(exc).__name__}: {exc}")


# ------------------------------------------------------------------------------------------
# FMUs: building and driving them directly through FMPy (no harness code in between)


def fmu_paths(names: Sequence[str] | None = None) -> dict[str, Path]:
    try:
        from fmus.build import ensure_built
    except ImportError as exc:
        raise NotAvailable(f"fmus.build.ensure_built: {exc}") from None
    try:
        with contextlib.redirect_stdout(sys.stderr):
            return ensure_built(names)
    except Exception as exc:  # a part that cannot be built yet
        raise NotAvailable(f"cannot build {names or 'the FMUs'}: {exc}") from None


class DirectFmu:
    """A co-simulation FMU driven step by step through FMPy's FMU2Slave."""

    def __init__(self, path: Path, parameters: Mapping[str, float] | None = None) -> None:
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave

        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.type = {v.name: v.type for v in self.md.modelVariables}
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.outputs = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self._dir = extract(str(path))
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName="validate")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        if parameters:
            self.set(parameters)

    def set(self, values: Mapping[str, float]) -> None:
        real = [n for n in values if self.type[n] == "Real"]
        other = [n for n in values if self.type[n] != "Real"]
        self.fmu.setReal([self.vr[n] for n in real], [float(values[n]) for n in real])
        if other:
            self.fmu.setInteger([self.vr[n] for n in other], [int(values[n]) for n in other])

    def get(self, names: Sequence[str]) -> list[float]:
        real = [n for n in names if self.type[n] == "Real"]
        other = [n for n in names if self.type[n] != "Real"]
        got = dict(zip(real, self.fmu.getReal([self.vr[n] for n in real]), strict=True))
        if other:
            got.update(zip(other, map(float, self.fmu.getInteger([self.vr[n] for n in other])),
                           strict=True))
        return [got[n] for n in names]

    def initialize(self, inputs: Mapping[str, float]) -> None:
        self.set(inputs)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.fmu.terminate()
        with contextlib.suppress(Exception):
            self.fmu.freeInstance()
        shutil.rmtree(self._dir, ignore_errors=True)


def run_fmu(path: Path, parameters: Mapping[str, float],
            schedule: Sequence[tuple[float, dict[str, float]]], t_end: float, h: float,
            outputs: Sequence[str]) -> dict[str, np.ndarray]:
    """Outputs at t = n*h of the FMU with piecewise-constant inputs (``schedule``)."""
    fmu = DirectFmu(path, parameters)
    n = int(round(t_end / h))
    t = np.arange(n + 1) * h
    switch = np.array([s for s, _ in schedule])
    data = np.empty((n + 1, len(outputs)))
    try:
        fmu.initialize(schedule[0][1])
        for k in range(n + 1):
            # inputs of t_k first: outputs with direct feedthrough (Fyf, ay) then belong to t_k
            u = schedule[int(np.searchsorted(switch, t[k] + 1e-12, side="right")) - 1][1]
            fmu.set(u)
            data[k] = fmu.get(outputs)
            if k < n:
                fmu.fmu.doStep(currentCommunicationPoint=t[k], communicationStepSize=h)
    finally:
        fmu.close()
    return {"time": t, **{name: data[:, i] for i, name in enumerate(outputs)}}


# ------------------------------------------------------------------------------------------
# checks


def check_environment() -> Section:
    rows: list[Row] = []
    trace: list[tuple[str, str]] = [("platform", platform.platform()),
                                    ("machine", platform.machine()),
                                    ("python", sys.version.split()[0])]
    ok_py = sys.version_info >= (3, 11)
    rows.append(Row(id="ENV-PYTHON", text="Python ≥ 3.11", measured=sys.version.split()[0],
                    limit="≥ 3.11", status="pass" if ok_py else "fail"))
    try:
        requires = metadata.requires("scmil") or []
    except metadata.PackageNotFoundError:
        requires = []
    if not requires:
        rows.append(_na("ENV-PACKAGES", "project packages installed", "scmil is not installed "
                        "(pip install -e .)"))
    for req in requires:
        if "extra ==" in req:
            continue
        m = re.match(r"^([A-Za-z0-9_.\-]+)\s*(?:>=\s*([0-9.]+))?", req)
        if not m:
            continue
        name, minimum = m.group(1), m.group(2)
        rid = f"ENV-PKG-{name}"
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            rows.append(Row(id=rid, text=f"{name} installed", measured="missing",
                            limit=f"≥ {minimum}" if minimum else "installed", status="fail",
                            reason=f"{name} is not installed"))
            continue
        trace.append((name, have))
        ok = minimum is None or _version_tuple(have) >= _version_tuple(minimum)
        rows.append(Row(id=rid, text=f"{name} installed, at least the required version",
                        measured=have, limit=f"≥ {minimum}" if minimum else "any",
                        status="pass" if ok else "fail",
                        reason="" if ok else f"{name} {have} is older than {minimum}"))
    from fmus.build import compiler_version

    cc = compiler_version()
    rows.append(Row(id="ENV-CC", text="C compiler available (builds the FMUs)",
                    measured=cc or "none", limit="found", status="pass" if cc else "fail",
                    reason="" if cc else "no cc/gcc/clang on PATH and $CC unset"))
    if cc:
        trace.append(("C compiler", cc))
    try:
        import fmpy

        trace.append(("FMPy platform", fmpy.platform))
    except ImportError:
        pass
    return Section(anchor="environment", title="Environment", rows=rows,
                   trace=[("Environment", trace)],
                   description="Interpreter, packages (minimum versions from the project's "
                               "metadata) and the C compiler.")


def _version_tuple(v: str) -> tuple[int, ...]:
    return tuple(int(p) for p in re.findall(r"\d+", v)[:3])


def check_fmu_validation(paths: Mapping[str, Path]) -> Section:
    from fmpy import read_model_description
    from fmpy.util import sha256_checksum
    from fmpy.validation import validate_fmu

    rows, trace = [], []
    for name, path in paths.items():
        try:
            problems = validate_fmu(str(path))
        except Exception as exc:
            rows.append(_error(f"FMU-{name}", f"{name}.fmu passes FMPy validation", exc))
            continue
        row = _row(f"FMU-{name}", f"{name}.fmu passes fmpy.validation.validate_fmu "
                   "(modelDescription schema, variables, structure)", float(len(problems)),
                   0.0, evidence=str(path))
        if problems:
            row.reason = "; ".join(problems[:5])
        rows.append(row)
        md = read_model_description(str(path))
        trace.append((name, [("path", str(path)), ("SHA-256", sha256_checksum(str(path))),
                             ("GUID", md.guid), ("FMI version", md.fmiVersion),
                             ("generation tool", md.generationTool or ""),
                             ("variables", str(len(md.modelVariables)))]))
    return Section(anchor="fmu-validation", title="FMU validation (FMPy)", rows=rows,
                   trace=trace, description="Every FMU the project builds, checked by FMPy's "
                                            "validator.")


def _rel_error(fmu: Mapping[str, np.ndarray], ref: Mapping[str, np.ndarray],
               signals: Mapping[str, float]) -> tuple[float, str]:
    """Largest max|fmu − ref| / max(range(ref), floor) over ``signals`` ({name: floor})."""
    worst, which = 0.0, ""
    for name, floor in signals.items():
        scale = max(float(np.ptp(ref[name])), floor)
        err = float(np.max(np.abs(fmu[name] - ref[name]))) / scale
        if not math.isfinite(err) or err > worst:
            worst, which = err, name
    return worst, which


def _overlay(path: Path, title: str, t: np.ndarray, fmu: Mapping[str, np.ndarray],
             ref: Mapping[str, np.ndarray], signals: Sequence[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(signals), 1, sharex=True, figsize=(7, 1.5 * len(signals) + 0.6),
                             constrained_layout=True)
    for ax, s in zip(np.atleast_1d(axes), signals, strict=True):
        ax.plot(t, ref[s], color="0.6", lw=3, label="reference")
        ax.plot(t, fmu[s], color="tab:blue", lw=1, label="FMU")
        ax.set_ylabel(s)
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=8, loc="best")
    np.atleast_1d(axes)[0].set_title(title, fontsize=10)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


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
            err, which = _rel_error(fmu, ref, VEHICLE_SIGNALS)
            rows.append(_row(rid, text, err, PLANT_REL_TOL,
                             evidence=f"max |FMU − ref| / range, worst signal {which}"))
            images.append(Image.from_png(_overlay(
                workdir / f"{rid}.png", text, fmu["time"], fmu, ref, ["y", "r", "ay", "Fyf"]),
                f"{rid}: FMU (blue) over the reference (grey)"))
        except NotAvailable as exc:
            rows.append(_na(rid, text, str(exc)))
        except Exception as exc:
            rows.append(_error(rid, text, exc))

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
            err, which = _rel_error(fmu, ref, sig)
            rows.append(_row(rid, text, err, PLANT_REL_TOL,
                             evidence=f"max |FMU − ref| / range, worst signal {which}"))
            images.append(Image.from_png(_overlay(
                workdir / f"{rid}.png", text.split(" vs ")[0].rstrip(", "), fmu["time"], fmu, ref,
                ["theta", "omega"]), f"{rid}: FMU (blue) over the reference (grey)"))
        except NotAvailable as exc:
            rows.append(_na(rid, text, str(exc)))
        except Exception as exc:
            rows.append(_error(rid, text, exc))
    return Section(anchor="plants", title="Plant FMUs vs independent references", rows=rows,
                   images=images,
                   description="FMUs driven directly through FMPy at a 1 ms communication step "
                               "with piecewise-constant inputs; references from "
                               "harness/reference_models.py (equations re-implemented in "
                               "Python, scipy DOP853 at rtol 1e-11, or closed form). Measured: "
                               "max |FMU − reference| / signal range, over all states and "
                               "outputs.")


def controller_inputs(t: float, names: Sequence[str]) -> dict[str, float]:
    """A synthetic input trajectory that visits the arbitration's regions: lateral drift; a
    driver-torque pulse toward the left lane with a vehicle there (TTC 2.5 s, high risk); then a
    lane change with the left lane free (low risk: LoSA goes to manual)."""
    w = 0.8
    ramp1 = min(max((t - 2.0) / 1.5, 0.0), 1.0) * (t < 3.5)
    ramp2 = min(max((t - 5.0) / 2.0, 0.0), 1.0)
    u = {
        "e_y": 0.4 * math.sin(w * t) + 0.9 * ramp1 + 2.5 * ramp2,
        "e_psi": 0.03 * math.cos(w * t) + (0.04 if 5.0 <= t < 7.0 else 0.0),
        "kappa": 0.001,
        "vx": 22.0,
        "vy": 0.05 * math.sin(1.3 * t),
        "r": 0.02 * math.sin(w * t),
        "theta": 0.06 * math.sin(w * t) + (0.3 if 5.0 <= t < 7.0 else 0.0),
        "omega": 0.06 * w * math.cos(w * t),
        "T_driver": 3.0 if (1.5 <= t < 3.5 or 5.0 <= t < 7.5) else 0.0,
        "ttc_left": 2.5 if 2.0 <= t < 4.5 else 30.0,
    }
    return {n: u.get(n, 0.001 if n.startswith("kappa_preview") else 0.0) for n in names}


def check_controller(paths: Mapping[str, Path], workdir: Path, t_end: float = 9.0) -> Section:
    rid_all = "CTRL-REF"
    text = "SharedController FMU (generated C) vs controller.reference (CasADi, Python)"
    try:
        if "SharedController" not in paths:
            raise NotAvailable("SharedController.fmu not built")
        try:
            from controller.reference import ControllerReference
        except ImportError as exc:
            raise NotAvailable(f"controller.reference: {exc}") from None
        ref = ControllerReference()
        fmu = DirectFmu(paths["SharedController"])
        names = list(ref.input_names)
        missing = [n for n in names if n not in fmu.inputs]
        if missing:
            raise AssertionError(f"FMU lacks the reference's inputs {missing}")
        compare = [n for n in CTRL_ABS_TOL if n in fmu.outputs]
        h = float(fmu.md.defaultExperiment.stepSize) if fmu.md.defaultExperiment and \
            fmu.md.defaultExperiment.stepSize else 0.01
        n = int(round(t_end / h))
        t = np.arange(n + 1) * h
        got = {c: np.empty(n + 1) for c in compare}
        want = {c: np.empty(n + 1) for c in compare}
        try:
            u0 = controller_inputs(0.0, names)
            fmu.initialize(u0)
            y0 = ref.initialize(u0)
            for c, v in zip(compare, fmu.get(compare), strict=True):
                got[c][0], want[c][0] = v, y0[c]
            for k in range(n):
                u = controller_inputs(t[k], names)
                fmu.set(u)
                fmu.fmu.doStep(currentCommunicationPoint=t[k], communicationStepSize=h)
                y = ref.step(u, h)
                for c, v in zip(compare, fmu.get(compare), strict=True):
                    got[c][k + 1], want[c][k + 1] = v, y[c]
        finally:
            fmu.close()
    except NotAvailable as exc:
        return Section(anchor="controller", title="Controller FMU vs Python reference",
                       rows=[_na(rid_all, text, str(exc))])
    except Exception as exc:
        return Section(anchor="controller", title="Controller FMU vs Python reference",
                       rows=[_error(rid_all, text, exc)])
    rows = []
    for c in compare:
        dev = float(np.max(np.abs(got[c] - want[c])))
        rows.append(_row(f"CTRL-{c}", f"{c}: max |FMU − reference| over {n} steps of "
                         f"{h:g} s", dev, CTRL_ABS_TOL[c],
                         unit="N·m" if c.startswith("T_") else ""))
    visited = {"LoSA range": f"{np.min(want['LoSA']):.2f}..{np.max(want['LoSA']):.2f}"
               if "LoSA" in want else "",
               "LoHA range": f"{np.min(want['LoHA']):.2f}..{np.max(want['LoHA']):.2f}"
               if "LoHA" in want else "",
               "|T_assist| max": f"{np.max(np.abs(want['T_assist'])):.2f} N·m"
               if "T_assist" in want else ""}
    plot_sig = [c for c in ("T_assist", "T_mpc", "LoHA", "LoSA") if c in compare]
    img = Image.from_png(_overlay(workdir / "ctrl.png", "controller: FMU vs reference", t,
                                  got, want, plot_sig), "FMU (blue) over the reference (grey)")
    return Section(anchor="controller", title="Controller FMU vs Python reference", rows=rows,
                   images=[img], trace=[("Trajectory visited", list(visited.items()))],
                   description="Open loop: both driven with the same synthetic inputs "
                               "(lateral drift, a driver-torque pulse, a TTC dip) so the "
                               "arbitration visits its regions.")


# --- plant co-simulation through the harness (determinism, convergence) ----------------------


def _plant_cosim(paths: Mapping[str, Path], h: float, t_end: float) -> dict[str, np.ndarray]:
    """Vehicle + Steering coupled through the harness master at communication step ``h``, the
    driver torque a smooth 0.5 Hz sine (a slalom) so the coupling is exercised continuously."""
    try:
        from harness.cosim.master import simulate
        from harness.cosim.recorder import Recorder
        from harness.cosim.system import System
        from harness.cosim.unit import Port, PythonUnit
        from harness.fmi.fmu_unit import FmuUnit
    except ImportError as exc:
        raise NotAvailable(f"harness co-simulation: {exc}") from None

    class Torque(PythonUnit):
        outputs = (Port("T_driver", "N.m", 0.0),)
        inputs = ()

        def update(self, t: float) -> None:
            self.y["T_driver"] = 1.5 * math.sin(math.pi * t)

    units = [FmuUnit(paths["Vehicle"], name="vehicle", parameters={"vx0": 20.0}),
             FmuUnit(paths["Steering"], name="steering"), Torque("driver")]
    system = System(units, [("steering.delta", "vehicle.delta"),
                            ("vehicle.Fyf", "steering.Fyf"),
                            ("driver.T_driver", "steering.T_driver")], base_step=h)
    system.fix("vehicle.Fx", 500.0)
    system.fix("steering.T_assist", 0.0)
    rec = Recorder(signals=["y", "psi", "r", "theta", "omega"])
    out = simulate(system, t_end, recorder=rec).as_dict()
    return {k: np.array(v) for k, v in out.items()}


#: columns that measure computing time (the controller's solve_time, solve_cpu_time,
#: step_time): they differ from run to run by nature and are left out of the comparison
WALL_CLOCK = re.compile(r"^(solve|step)\w*_time$")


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
        a = _plant_cosim(paths, 1e-3, 4.0)
        b = _plant_cosim(paths, 1e-3, 4.0)
        dev, ncol = _identical(a, b)
        rows.append(_row("DET-PLANT", text, dev, 0.0,
                         evidence=f"max |run1 − run2| over {ncol} columns"))
    except NotAvailable as exc:
        rows.append(_na("DET-PLANT", text, str(exc)))
    except Exception as exc:
        rows.append(_error("DET-PLANT", text, exc))
    name = scenario.stem if scenario else "scenario"
    text = (f"Closed-loop scenario {name} run twice (fresh FMU instances): bit-identical "
            "time series")
    try:
        if scenario is None:
            raise NotAvailable("no scenario given")
        a = _scenario_series(scenario, paths, duration)
        b = _scenario_series(scenario, paths, duration)
        dev, ncol = _identical(a, b)
        rows.append(_row("DET-SCENARIO", text, dev, 0.0,
                         evidence=f"max |run1 − run2| over {ncol} columns, "
                                  f"{len(a['time'])} rows (computing-time columns "
                                  f"{', '.join(c for c in a if WALL_CLOCK.match(c))} "
                                  "excluded)"))
    except NotAvailable as exc:
        rows.append(_na("DET-SCENARIO", text, str(exc)))
    except Exception as exc:
        rows.append(_error("DET-SCENARIO", text, exc))
    return Section(anchor="determinism", title="Determinism", rows=rows,
                   description="The same inputs must give the same results, bit for bit, so "
                               "that regression tolerances measure model changes, not noise.")


def _scenario_series(path: Path, paths: Mapping[str, Path], duration: float | None,
                     plant_step: float | None = None) -> dict[str, np.ndarray]:
    try:
        from harness.scenario import load_scenario
        from harness.scenario.runner import simulate_scenario
    except ImportError as exc:
        raise NotAvailable(f"scenario runner: {exc}") from None
    sc = load_scenario(path)
    if duration is not None:
        import dataclasses

        sc = dataclasses.replace(sc, duration=min(sc.duration, duration))
    if plant_step is not None:
        import dataclasses

        sc = dataclasses.replace(sc, base_step=min(sc.base_step, plant_step),
                                 rates={**sc.rates, "plant": plant_step})
    series, _, error, _ = simulate_scenario(sc, paths)
    if error:
        raise RuntimeError(f"run of {path.name} failed: {error}")
    return {k: np.asarray(v, dtype=float) for k, v in series.items()}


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
        ref = _plant_cosim(paths, 2.5e-4, 4.0)
        errors = []
        for h in steps:
            run = _plant_cosim(paths, h, 4.0)
            idx = np.rint(run["time"] / 2.5e-4).astype(int)
            errors.append(float(np.max(np.abs(run["y"] - ref["y"][idx]))))
        orders = [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]
        rows += [_row("CONV-ORDER", text_order, min(orders), CONV_MIN_ORDER, op=">=",
                      evidence="orders " + ", ".join(f"{o:.2f}" for o in orders)),
                 _row("CONV-ERROR-1MS", text_err, errors[-1], CONV_MAX_ERROR_1MS, unit="m")]
        curves.append(("plant co-simulation: max |y(h) − y(0.25 ms)|", steps, errors))
        trace += [(f"plant, h = {h * 1e3:g} ms", f"{e:.3g} m")
                  for h, e in zip(steps, errors, strict=True)]
    except NotAvailable as exc:
        rows += [_na("CONV-ORDER", text_order, str(exc)), _na("CONV-ERROR-1MS", text_err,
                                                               str(exc))]
    except Exception as exc:
        rows += [_error("CONV-ORDER", text_order, exc), _error("CONV-ERROR-1MS", text_err, exc)]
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
        ref = _scenario_series(scenario, paths, duration, plant_step=2.5e-4)
        errors = []
        for h in steps:
            run = _scenario_series(scenario, paths, duration, plant_step=h)
            if run["time"].shape != ref["time"].shape:
                raise AssertionError("runs recorded different time grids")
            errors.append(float(np.max(np.abs(run["e_y"] - ref["e_y"]))))
        orders = [math.log2(errors[i] / errors[i + 1]) for i in range(len(errors) - 1)]
        rows += [_row("CONV-LOOP-ORDER", text_lorder, min(orders), CONV_MIN_ORDER, op=">=",
                      evidence="orders " + ", ".join(f"{o:.2f}" for o in orders)),
                 _row("CONV-LOOP-1MS", text_lerr, errors[1], CONV_MAX_ERROR_1MS, unit="m")]
        curves.append((f"closed loop {name}: max |e_y(h) − e_y(0.25 ms)|", steps, errors))
        trace += [(f"closed loop, plant h = {h * 1e3:g} ms", f"{e:.3g} m")
                  for h, e in zip(steps, errors, strict=True)]
    except NotAvailable as exc:
        rows += [_na("CONV-LOOP-ORDER", text_lorder, str(exc)),
                 _na("CONV-LOOP-1MS", text_lerr, str(exc))]
    except Exception as exc:
        rows += [_error("CONV-LOOP-ORDER", text_lorder, exc),
                 _error("CONV-LOOP-1MS", text_lerr, exc)]
    images = []
    if curves:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.6), constrained_layout=True)
        for label, steps, errors in curves:
            h = np.array(steps) * 1e3
            ax.loglog(h, errors, "o-", label=label)
            ax.loglog(h, errors[-1] * h / h[-1], "--", color="0.6", lw=1)
        ax.set_xlabel("communication step of the plant [ms]  (dashed: order 1)")
        ax.set_ylabel("error [m]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.savefig(workdir / "conv.png", dpi=80)
        plt.close(fig)
        images.append(Image.from_png(workdir / "conv.png", "Error against the step"))
    return Section(anchor="convergence", title="Communication-step convergence", rows=rows,
                   images=images, trace=[("Errors", trace)] if trace else [],
                   description="Zero-order-hold coupling (the master's Jacobi stepping) "
                               "converges with order 1. Plant alone: a 0.5 Hz driver-torque "
                               "slalom; closed loop: only the plant's step changes.")


# ------------------------------------------------------------------------------------------


def run_checks(scenario: Path | None = DETERMINISM_SCENARIO, duration: float | None = None,
               log: Callable[[str], None] = print) -> list[Section]:
    sections = []
    with tempfile.TemporaryDirectory(prefix="scmil-validate-") as tmp:
        workdir = Path(tmp)
        for title, fn in (("environment", check_environment),):
            log(f"validate: {title}")
            sections.append(fn())
        try:
            paths = fmu_paths()
        except NotAvailable as exc:
            paths = {}
            log(f"validate: FMUs not available: {exc}")
        if "SharedController" not in paths:
            with contextlib.suppress(NotAvailable):
                paths.update(fmu_paths(["SharedController"]))
        steps: list[tuple[str, Callable[[], Section]]] = [
            ("FMU validation", lambda: check_fmu_validation(paths)),
            ("plants vs references", lambda: check_plants(paths, workdir)),
            ("controller vs reference", lambda: check_controller(paths, workdir)),
            ("determinism", lambda: check_determinism(paths, scenario, duration)),
            ("convergence", lambda: check_convergence(paths, workdir, scenario, duration)),
        ]
        for title, fn in steps:
            t0 = time.perf_counter()
            sec = fn()
            log(f"validate: {title}: {sec.status} ({time.perf_counter() - t0:.1f} s)")
            sections.append(sec)
        if not paths:
            sections[1].rows.append(_na("FMU-ALL", "FMUs built", "fmus.build could not build"))
    return sections


def write_validation(sections: list[Section], out: Path) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    html = render_html("scmil toolchain validation", sections,
                       subtitle=f"{platform.node()} · {platform.platform()}")
    suites = [Suite(name=f"validate.{s.anchor}", cases=[
        Case(name=f"{r.id}: {r.text}", classname=f"scmil.validate.{s.anchor}", status=r.status,
             message=r.reason or f"measured {r.measured}, required {r.limit}",
             details=f"measured {r.measured}, required {r.limit}. {r.reason}".strip())
        for r in s.rows]) for s in sections]
    summary = {"passed": all(s.status == "pass" for s in sections),
               "checks": [{"section": s.title, "id": r.id, "text": r.text, "status": r.status,
                           "measured": r.measured, "limit": r.limit, "reason": r.reason}
                          for s in sections for r in s.rows]}
    paths = {"html": write_html(out / "validation.html", html),
             "junit": write_junit(out / "validation.xml", suites, name="scmil validate"),
             "summary": out / "validation.json"}
    paths["summary"].write_text(json.dumps(summary, indent=2), encoding="utf-8")
    return paths
