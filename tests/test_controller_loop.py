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
from harness.fmu_unit import FmuUnit
from harness.master import Master
from harness.portmap import PORTMAP_DIR
from harness.road import Road, RoadUnit, Segment
from harness.speed import SpeedUnit
from harness.system import System
from harness.unit import Port, PythonUnit

P = load_params()


class Hold(PythonUnit):
    """Constant driver torque and time-to-collision (no driver, no traffic)."""

    outputs = (Port("T_driver", "N.m"), Port("ttc_left", "s", 1e3))
    feedthrough = False


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    from fmus.build import ensure_built

    return {k: Path(v) for k, v in ensure_built().items()}


def _loop(fmus: dict[str, Path], t_end: float) -> dict[str, np.ndarray]:
    road = Road([Segment(100.0, 0.0), Segment(60.0, 0.0, 1 / 500), Segment(600.0, 1 / 500)])

    def fmu(model: str, name: str, step: float, **params: float) -> FmuUnit:
        return FmuUnit(fmus[model], name=name, portmap=PORTMAP_DIR / f"{model}.toml",
                       parameters=params, step_size=step)

    veh = fmu("Vehicle", "vehicle", 1e-3, vx0=20.0)
    ste = fmu("Steering", "steering", 1e-3)
    ctl = fmu("SharedController", "controller", P.Ts_ctrl)
    units = [veh, ste, ctl, RoadUnit(road, preview_n=P.N, preview_dt=P.Ts, step_size=P.Ts_ctrl),
             SpeedUnit(20.0, step_size=0.01), Hold("env")]
    con = [("steering.delta", "vehicle.delta"), ("vehicle.Fyf", "steering.Fyf"),
           ("speed.Fx", "vehicle.Fx"), ("vehicle.vx", "speed.vx"),
           ("controller.T_assist", "steering.T_assist"), ("env.T_driver", "steering.T_driver"),
           ("env.T_driver", "controller.T_driver"), ("env.ttc_left", "controller.ttc_left")]
    con += [(f"vehicle.{p}", f"road.{p}") for p in ("x", "y", "psi", "vx")]
    con += [(f"road.{p}", f"controller.{p}") for p in ("e_y", "e_psi", "kappa")]
    con += [(f"road.kappa_preview_{k}", f"controller.kappa_preview_{k}")
            for k in range(1, P.N + 1)]
    con += [(f"vehicle.{p}", f"controller.{p}") for p in ("vx", "vy", "r")]
    con += [(f"steering.{p}", f"controller.{p}") for p in ("theta", "omega")]
    system = System(units, con, base_step=1e-3, steps={u.name: u.step_size for u in units})
    rec = Master(system).run(t_end)
    return rec.as_dict()


def test_lane_keeping_on_500m_curve_at_20mps(fmus) -> None:
    res = _loop(fmus, 22.0)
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
