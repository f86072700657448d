"""Stability margins of the LoHA loop (issue 11): why the haptic spring is closed at 1 kHz.

The loop: the steering column of the controller's nominal model, ``J theta'' + B theta' +
K theta = T`` (K = trail*Cf/ratio^2, the aligning stiffness the LoHA damping rule uses), under
the LoHA law at LoHA = 1, ``T = -K_max theta - B_add omega`` with B_add = B_eq - B + B_loha
(controller/step.py), sampled every h with the controller FMU's one step of delay (outputs at
t + h come from the inputs at t) and held. Discrete loop transfer (python-control):
``L(z) = z^-1 [K_max, B_add] (zI - Ad)^-1 Bd`` with the zero-order-hold plant (Ad, Bd) at h.
Gain / phase margins and the closed-loop damping ratio are shown at the old 100 Hz and at the
FMU's Ts_ctrl; the check judges the latter.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import control
import numpy as np

from controller.params import load_params
from harness.validation.common import timed
from reports.html import Row, Section

#: acceptance: classic robustness margins and a well-damped column at LoHA = 1
PM_MIN_DEG = 45.0
GM_MIN = 2.0
ZETA_MIN = 0.4


@dataclass(frozen=True)
class LoopMargins:
    h: float
    gain_margin: float  # factor (inf: no phase crossover)
    phase_margin_deg: float
    crossover: float  # rad/s, gain crossover
    damping: float  # smallest damping ratio of the closed-loop poles


def loop_gains(values: dict[str, float]) -> tuple[float, float, float, float, float]:
    """``(J, B, K, K_max, B_add)`` of the LoHA loop at LoHA = 1 from controller parameters."""
    J, B = values["J"], values["B"]
    K = values["trail"] * values["Cf"] / values["ratio"] ** 2
    K_max = values["K_max"]
    B_eq = B * math.sqrt((K + K_max) / K)
    return J, B, K, K_max, B_eq - B + values["B_loha"]


def loop_transfer(values: dict[str, float], h: float) -> control.StateSpace:
    """Discrete loop transfer ``L(z)`` at period ``h`` (see the module docstring)."""
    J, B, K, K_max, B_add = loop_gains(values)
    plant = control.ss([[0.0, 1.0], [-K / J, -B / J]], [[0.0], [1.0 / J]],
                       [[K_max, B_add]], [[0.0]])
    delay = control.tf([1.0], [1.0, 0.0], h)
    return control.series(delay, control.c2d(plant, h, method="zoh"))


def margins(values: dict[str, float], h: float) -> LoopMargins:
    L = loop_transfer(values, h)
    with warnings.catch_warnings():  # python-control falls back to its frequency-response
        warnings.simplefilter("ignore")  # method on this loop; the result is what is shown
        gm, pm, _sm, _wpc, wgc, _wms = control.stability_margins(L)
    cl = control.feedback(L, 1)
    poles = control.poles(cl)
    s = np.log(poles.astype(complex)) / h  # z = exp(s h)
    zeta = float(np.min(-s.real / np.abs(s)))
    return LoopMargins(h=h, gain_margin=float(gm), phase_margin_deg=float(pm),
                       crossover=float(wgc), damping=zeta)


def _fmt(x: float, unit: str = "") -> str:
    return ("inf" if math.isinf(x) else f"{x:.3g}") + (f" {unit}" if unit else "")


def check_loha_margins() -> Section:
    """Validation section: margins at the FMU's Ts_ctrl (judged); the same law closed at the
    old 100 Hz is given in the description for comparison."""
    params = load_params()
    values = params.values
    m = margins(values, params.Ts_ctrl)
    tag = f"{1 / params.Ts_ctrl:.0f} Hz"
    rows = []
    for rid, text, val, lim, unit in (
            ("PM", "phase margin", m.phase_margin_deg, PM_MIN_DEG, "deg"),
            ("GM", "gain margin (factor)", m.gain_margin, GM_MIN, ""),
            ("ZETA", "closed-loop damping ratio", m.damping, ZETA_MIN, "")):
        rows.append(timed(Row(
            id=f"LOHA-{rid}", text=f"LoHA loop at LoHA = 1, closed at {tag}: {text}",
            measured=_fmt(val, unit), limit=f"≥ {_fmt(lim, unit)}",
            status="pass" if val >= lim else "fail",
            reason="" if val >= lim else f"measured {_fmt(val, unit)}, required "
                                         f"≥ {_fmt(lim, unit)}",
            evidence=f"crossover {m.crossover:.3g} rad/s; python-control stability_margins")))
    J, B, K, K_max, B_add = loop_gains(values)
    slow = margins(values, 0.01)
    return Section(
        anchor="loha-margins", title="LoHA loop margins", rows=rows,
        description=(f"Column J = {J:g} kg m², B = {B:g} N m s/rad, aligning K = {K:.3g} N m/rad; "
                     f"LoHA law K_max = {K_max:g} N m/rad, B_add = {B_add:.3g} N m s/rad; one step "
                     f"of delay + zero-order hold at the loop period. For comparison, the same "
                     f"law closed at 100 Hz: phase margin {_fmt(slow.phase_margin_deg, 'deg')}, "
                     f"gain margin {_fmt(slow.gain_margin)}, damping ratio {_fmt(slow.damping)}."))
