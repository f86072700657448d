"""Closed loop through the harness: Vehicle + Steering + SharedController FMUs + road unit.

No driver torque: the automation alone keeps the lane at 20 m/s on a 500 m radius left curve
entered through a clothoid, despite the mismatch between the plant (Pacejka tyres, friction)
and the controller's linear prediction model.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.params import load_params
from harness.commands.bench_mpc import lane_keeping_loop

P = load_params()


@pytest.fixture(scope="module")
def fmus() -> dict[str, Path]:
    from fmus.build import ensure_built

    return {k: Path(v) for k, v in ensure_built().items()}


def test_lane_keeping_on_500m_curve_at_20mps(fmus) -> None:
    res = lane_keeping_loop(fmus, 22.0)
    t, e_y = res["time"], res["e_y"]
    # the car reaches the arc at s = 160 m (t ~ 8 s); judge from 2 s after the clothoid's end
    settled = t >= 10.0
    assert np.abs(e_y[settled]).max() < 0.1
    assert np.abs(e_y).max() < 0.3  # in lane during the entry transient too
    assert np.all(res["mpc_status"] == 0)
    assert np.abs(res["T_assist"]).max() <= 15.0
    # really on the curve, really steering against the aligning torque
    assert res["kappa"][-1] == pytest.approx(1 / 500)
    assert res["T_assist"][-1] > 0.5 and res["theta"][-1] > 0.05
    assert abs(res["vx"][-1] - 20.0) < 0.5


def test_large_initial_offset_recovers_with_bounds_active(fmus) -> None:
    """Start 1.2 m left of the centre: the torque-rate bound is active, the QP stays feasible."""
    res = lane_keeping_loop(fmus, 8.0, e_y0=1.2)
    assert np.all(res["mpc_status"] == 0)
    assert res["mpc_iterations"].max() >= 2  # active-set changes happened
    dT = np.abs(np.diff(res["T_mpc"][::10]))  # one sample per controller step
    bound = P.tunable["dT_max"] * P.Ts_mpc
    assert dT.max() == pytest.approx(bound, rel=1e-6)  # rate bound reached, not exceeded
    assert np.abs(res["e_y"][res["time"] >= 6.0]).max() < 0.1
