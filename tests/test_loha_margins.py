"""LoHA loop margins (harness/validation/loha_margins.py, python-control) against an
independent computation: the sampled loop built by hand (scipy expm for the zero-order hold,
numpy for the eigenvalues and the frequency response)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from controller.params import load_params
from harness.validation.loha_margins import check_loha_margins, loop_gains, margins

VALUES = load_params().values


def _sampled(h: float):
    J, B, K, K_max, B_add = loop_gains(VALUES)
    A = np.array([[0.0, 1.0], [-K / J, -B / J]])
    b = np.array([[0.0], [1.0 / J]])
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2:] = A, b
    E = expm(M * h)
    return E[:2, :2], E[:2, 2:], np.array([[K_max, B_add]])


def _closed_loop_damping(h: float) -> float:
    """Poles of [x; u] with u(k+1) = -k x(k) (one step of delay), mapped by s = ln(z)/h."""
    Ad, Bd, k = _sampled(h)
    M = np.block([[Ad, Bd], [-k, np.zeros((1, 1))]])
    s = np.log(np.linalg.eigvals(M).astype(complex)) / h
    return float(np.min(-s.real / np.abs(s)))


def _frequency_margins(h: float) -> tuple[float, float]:
    """Phase margin (deg) at |L| = 1 and gain margin at the -180 deg crossing, from
    L(e^jwh) = e^-jwh k (e^jwh I - Ad)^-1 Bd on a dense grid up to Nyquist."""
    Ad, Bd, k = _sampled(h)
    w = np.linspace(1e-2, math.pi / h * 0.999, 200001)
    z = np.exp(1j * w * h)
    L = np.array([(k @ np.linalg.solve(zi * np.eye(2) - Ad, Bd))[0, 0] / zi for zi in z[::50]])
    w = w[::50]
    mag, ph = np.abs(L), np.unwrap(np.angle(L))
    i = int(np.nonzero((mag[:-1] >= 1) & (mag[1:] < 1))[0][0])
    pm = 180.0 + math.degrees(np.interp(1.0, [mag[i + 1], mag[i]], [ph[i + 1], ph[i]]))
    j = np.nonzero((ph[:-1] > -math.pi) & (ph[1:] <= -math.pi))[0]
    gm = math.inf if len(j) == 0 else 1.0 / float(np.interp(-math.pi, [ph[j[0] + 1], ph[j[0]]],
                                                            [mag[j[0] + 1], mag[j[0]]]))
    return pm, gm


@pytest.mark.parametrize("h", [0.01, 0.001])
def test_margins_match_the_independent_computation(h: float) -> None:
    m = margins(VALUES, h)
    assert m.damping == pytest.approx(_closed_loop_damping(h), abs=1e-6)
    pm, gm = _frequency_margins(h)
    assert m.phase_margin_deg == pytest.approx(pm, abs=0.5)
    if math.isinf(gm):
        assert math.isinf(m.gain_margin) or m.gain_margin > 50
    else:
        assert m.gain_margin == pytest.approx(gm, rel=0.02)


def test_the_damped_spring_needs_the_fast_loop() -> None:
    """The design: with the haptic damping, closed at 1 kHz the loop is well damped with wide
    margins; the same law at the old 100 Hz (one step of delay) would ring."""
    fast, slow = margins(VALUES, load_params().Ts_ctrl), margins(VALUES, 0.01)
    assert fast.phase_margin_deg >= 45 and fast.gain_margin >= 2 and fast.damping >= 0.9
    assert slow.damping < 0.4 and slow.phase_margin_deg < 45
    sec = check_loha_margins()
    assert [r.id for r in sec.rows] == ["LOHA-PM", "LOHA-GM", "LOHA-ZETA"]
    assert all(r.status == "pass" for r in sec.rows) and "100 Hz" in sec.description
