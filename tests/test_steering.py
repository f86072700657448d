"""Steering FMU against analytical solutions, its saturation and end stops, and coupled return."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import fmi2Error


def start(path, name: str) -> float:
    md = read_model_description(str(path))
    return float(next(v.start for v in md.modelVariables if v.name == name))


@pytest.mark.parametrize(
    "torque_input, torque", [("T_driver", 2.0), ("T_driver", -3.0), ("T_assist", 1.5)]
)
def test_torque_step_matches_analytical_solution(plant_fmus, open_fmu, torque_input, torque):
    """J w' = T - B w:  w = T/B (1 - e^{-t/tau}), theta = T/B (t - tau (1 - e^{-t/tau})), tau = J/B.

    The RK4 error at 0.5 ms with tau = 0.125 s is ~(h/tau)^4/120 ~ 1e-12 relative; 1e-8 leaves
    margin for round-off while any wrong factor or sign is off by orders of magnitude.
    """
    path = plant_fmus["Steering"]
    j, b = start(path, "J"), start(path, "B")
    tau = j / b
    s = open_fmu(path)
    s.set(**{torque_input: torque})
    h = 0.005
    for k in range(1, 101):  # 0.5 s: theta stays well inside the end stops
        s.step(h)
        t = k * h
        omega_ref = torque / b * (1.0 - math.exp(-t / tau))
        theta_ref = torque / b * (t - tau * (1.0 - math.exp(-t / tau)))
        theta, omega, delta = s.get("theta", "omega", "delta")
        assert omega == pytest.approx(omega_ref, rel=1e-8, abs=1e-12)
        assert theta == pytest.approx(theta_ref, rel=1e-8, abs=1e-12)
        assert delta == pytest.approx(theta / start(path, "ratio"), rel=1e-14)


@pytest.mark.parametrize(
    "request_nm, applied", [(40.0, 15.0), (-40.0, -15.0), (10.0, 10.0), (15.0, 15.0)]
)
def test_assist_is_saturated_at_15_nm(plant_fmus, open_fmu, request_nm, applied):
    path = plant_fmus["Steering"]
    j, b = start(path, "J"), start(path, "B")
    s = open_fmu(path)
    s.set(T_assist=request_nm)
    assert s.get1("T_assist_applied") == applied  # direct feedthrough, before any step
    s.step(0.05)
    omega_ref = applied / b * (1.0 - math.exp(-0.05 * b / j))  # the dynamics see the limit too
    assert s.get1("omega") == pytest.approx(omega_ref, rel=1e-8)


def test_self_aligning_torque_sign_and_feedthrough(plant_fmus, open_fmu):
    path = plant_fmus["Steering"]
    trail, ratio = start(path, "trail"), start(path, "ratio")
    s = open_fmu(path)
    s.set(Fyf=3000.0)  # front force to the left (as in a left turn)
    assert s.get1("T_align") == pytest.approx(-trail * 3000.0 / ratio, rel=1e-14)
    s.step(0.1)
    assert s.get1("omega") < 0.0  # pushes the wheel to the right, back toward centre


def test_end_stop_holds_the_wheel(plant_fmus, open_fmu):
    path = plant_fmus["Steering"]
    s = open_fmu(path)
    s.set(T_driver=20.0)
    for _ in range(200):
        s.step(0.01)
    theta, omega = s.get("theta", "omega")
    assert theta == start(path, "theta_max") and omega == 0.0
    s.set(T_driver=-20.0)  # leaving the stop works
    s.step(0.01)
    assert s.get1("omega") < 0.0


@pytest.mark.parametrize("ratio", [15.0, 10.0])
def test_end_stop_delta_vs_the_vehicle_delta_range(plant_fmus, open_fmu, ratio):
    """|delta| <= theta_max/ratio: inside the Vehicle's delta range with the default ratio only;
    with ratio = 10 the Steering's delta at the stop exceeds it and the Vehicle refuses it."""
    steering, vehicle = plant_fmus["Steering"], plant_fmus["Vehicle"]
    delta_max = next(
        float(v.max)
        for v in read_model_description(str(vehicle)).modelVariables
        if v.name == "delta"
    )
    s = open_fmu(steering, ratio=ratio)
    s.set(T_driver=20.0)
    for _ in range(200):
        s.step(0.01)
    delta = s.get1("delta")
    assert delta == pytest.approx(start(steering, "theta_max") / ratio, rel=1e-14)
    v = open_fmu(vehicle)
    if ratio == start(steering, "ratio"):
        assert delta <= delta_max
        v.set(delta=delta)
    else:
        assert delta > delta_max
        with pytest.raises(FMICallException):
            v.set(delta=delta)
        assert "outside the allowed range" in v.callbacks.messages(fmi2Error)[-1]


def test_released_wheel_returns_to_centre_with_vehicle(plant_fmus, open_fmu):
    """Bare FMPy loop Steering <-> Vehicle: delta -> vehicle, Fyf -> steering, h = 1 ms.

    The driver holds 3 N.m for 1 s (a left turn builds up), then releases: the self-aligning
    torque has to bring the wheel back toward centre and the car back to straight running.
    """
    steer = open_fmu(plant_fmus["Steering"], name="steering")
    car = open_fmu(plant_fmus["Vehicle"], name="vehicle", vx0=20.0, Crr=0.0, CdA=0.0)
    h = 0.001
    theta_log, r_log = [], []
    for k in range(4000):
        t = k * h
        steer.set(T_driver=3.0 if t < 1.0 else 0.0, Fyf=car.get1("Fyf"))
        car.set(delta=steer.get1("delta"))
        steer.step(h)
        car.step(h)
        theta_log.append(steer.get1("theta"))
        r_log.append(car.get1("r"))
    theta = np.array(theta_log)
    r = np.array(r_log)
    i_release = 1000
    peak = np.max(np.abs(theta[:i_release]))
    assert theta[i_release - 1] > 0.05 and r[i_release - 1] > 0.02  # it did turn left
    assert np.all(np.isfinite(theta))
    assert np.max(np.abs(theta[-500:])) < 0.05 * peak  # back near centre in the last 0.5 s
    assert np.max(np.abs(r[-500:])) < 0.05 * np.max(np.abs(r))
