"""Vehicle FMU against independent references: scipy ODE solution, linear single-track theory."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description
from scipy.integrate import solve_ivp

G = 9.81


def params(path) -> dict[str, float]:
    md = read_model_description(str(path))
    return {
        v.name: float(v.start) for v in md.modelVariables if v.causality in ("parameter", "input")
    }


def vehicle_rhs(p: dict[str, float], delta: float, fx: float):
    """The equations of models/vehicle/README.md, written again from the README (not the C)."""
    m, iz, lf, lr = p["m"], p["Iz"], p["lf"], p["lr"]
    length = lf + lr
    fzf, fzr = m * p["g"] * lr / length, m * p["g"] * lf / length

    def tyre(alpha, c_alpha, fz):
        d = p["mu"] * fz
        b = c_alpha / (p["C_tyre"] * d)
        e = p["E_tyre"]
        return d * math.sin(
            p["C_tyre"] * math.atan(b * alpha - e * (b * alpha - math.atan(b * alpha)))
        )

    fx_max = p["mu"] * m * p["g"]  # the tyres transmit at most mu m g along x
    fx = min(max(fx, -fx_max), fx_max)

    def f(t, s):
        _, _, psi, vx, vy, r = s
        vx = max(vx, 0.0)
        v_eff = max(vx, p["v_low"])
        w = min(1.0, max(0.0, vx / p["v_low"]))
        fyf = w * tyre(delta - math.atan2(vy + lf * r, v_eff), p["Cf"], fzf)
        fyr = w * tyre(-math.atan2(vy - lr * r, v_eff), p["Cr"], fzr)
        res = 0.5 * p["rho_air"] * p["CdA"] * vx * abs(vx) + p["Crr"] * m * p["g"] * math.tanh(
            vx / 0.1
        )
        relax = (1.0 - w) / p["tau_stop"]
        dvx = (fx - fyf * math.sin(delta) - res) / m + vy * r
        if vx <= 0.0:
            dvx = max(dvx, 0.0)
        return [
            vx * math.cos(psi) - vy * math.sin(psi),
            vx * math.sin(psi) + vy * math.cos(psi),
            r,
            dvx,
            (fyf * math.cos(delta) + fyr) / m - vx * r - relax * vy,
            (lf * fyf * math.cos(delta) - lr * fyr) / iz - relax * r,
        ]

    return f


STATES = ["x", "y", "psi", "vx", "vy", "r"]


def test_matches_scipy_solution_of_the_documented_equations(plant_fmus, open_fmu):
    """Piecewise-constant steer and force, into the nonlinear tyre range, 4 s at 20 m/s.

    The FMU integrates with RK4 at 0.5 ms; the fastest mode (lateral/yaw, tau ~ m*vx/(Cf+Cr) ~
    0.1 s) gives a global RK4 error of order (h/tau)^4 ~ 6e-10 relative (measured: 2e-10 on vy);
    solve_ivp runs DOP853 at rtol 1e-11. The 1e-8 tolerance (relative to each signal's range)
    leaves a factor ~20 over that estimate and is far below any modelling difference (a wrong
    sign, factor or term shows up at 1e-3 or more).
    """
    path = plant_fmus["Vehicle"]
    p = params(path)
    s = open_fmu(path, vx0=20.0, psi0=0.3)
    profile = [(1.0, 0.01, 500.0), (1.5, 0.06, 0.0), (1.5, -0.04, -2000.0)]  # (duration, delta, Fx)
    h = 0.01
    state = [0.0, 0.0, 0.3, 20.0, 0.0, 0.0]
    fmu_rows, ref_rows = [], []
    for duration, delta, fx in profile:
        s.set(delta=delta, Fx=fx)
        n = round(duration / h)
        t_eval = np.arange(1, n + 1) * h
        sol = solve_ivp(
            vehicle_rhs(p, delta, fx),
            (0.0, duration),
            state,
            method="DOP853",
            t_eval=t_eval,
            rtol=1e-11,
            atol=1e-12,
        )
        assert sol.success
        for _ in range(n):
            s.step(h)
            fmu_rows.append(s.get(*STATES))
        ref_rows.extend(sol.y.T)
        state = list(sol.y[:, -1])
    fmu_arr, ref_arr = np.array(fmu_rows), np.array(ref_rows)
    scale = np.ptp(ref_arr, axis=0) + 1e-3
    err = np.max(np.abs(fmu_arr - ref_arr), axis=0) / scale
    assert np.all(err < 1e-8), dict(zip(STATES, err, strict=True))
    # the manoeuvre really was nonlinear: the front tyre went well past the linear range
    assert np.max(np.abs(np.array(ref_rows)[:, 5])) > 0.3


def linear_yaw_gain(p: dict[str, float], vx: float) -> float:
    length = p["lf"] + p["lr"]
    k = p["m"] / length * (p["lr"] / p["Cf"] - p["lf"] / p["Cr"])
    return vx / (length + k * vx**2)


@pytest.mark.parametrize("vx", [10.0, 20.0, 30.0])
@pytest.mark.parametrize("scale_f, scale_r", [(1.0, 1.0), (0.8, 1.2), (1.2, 0.8)])
def test_steady_state_yaw_gain_matches_linear_single_track(
    plant_fmus, open_fmu, vx, scale_f, scale_r
):
    """r/delta = vx / (L + K vx^2) at 0.5 deg; cornering stiffnesses scaled +-20% (robustness)."""
    path = plant_fmus["Vehicle"]
    p = params(path)
    p["Cf"] *= scale_f
    p["Cr"] *= scale_r
    s = open_fmu(path, vx0=vx, Crr=0.0, CdA=0.0, Cf=p["Cf"], Cr=p["Cr"])
    delta = math.radians(0.5)
    h = 0.01
    for _ in range(400):  # 4 s: > 10 time constants of the yaw mode at these speeds
        fyf, vy, r = s.get("Fyf", "vy", "r")
        # hold speed: dvx/dt = (Fx - Fyf sin(delta))/m + vy r = 0
        s.set(delta=delta, Fx=fyf * math.sin(delta) - p["m"] * vy * r)
        s.step(h)
    r, vx_end, ay = s.get("r", "vx", "ay")
    assert vx_end == pytest.approx(vx, rel=1e-3)
    assert r / delta == pytest.approx(linear_yaw_gain(p, vx_end), rel=0.02)
    assert ay == pytest.approx(vx_end * r, rel=1e-3)  # steady turn: ay = vx * r


@pytest.mark.parametrize("mu", [1.0, 0.5])
def test_lateral_acceleration_is_bounded_by_friction(plant_fmus, open_fmu, mu):
    path = plant_fmus["Vehicle"]
    s = open_fmu(path, vx0=20.0, Crr=0.0, CdA=0.0)
    s.set(mu=mu)  # tunable: also settable after initialization
    ay_max = 0.0
    for k in range(300):
        s.set(delta=min(0.25, 0.01 * k))  # ramp to a steer far beyond the tyre peak
        s.step(0.01)
        ay_max = max(ay_max, abs(s.get1("ay")))
    assert ay_max <= mu * G * (1.0 + 1e-9)
    assert ay_max > 0.8 * mu * G  # it did reach the friction limit


@pytest.mark.parametrize("mu, fx", [(0.3, -20000.0), (0.3, 20000.0), (0.6, -30000.0)])
def test_longitudinal_force_is_bounded_by_friction(plant_fmus, open_fmu, mu, fx):
    """Straight line, |Fx| far above mu m g: the wheels transmit exactly +-mu m g, so
    m ax = +-mu m g - F_res (drag and rolling resistance are not tyre-road friction forces),
    and the speed follows the scipy solution of the README's equations (which clip Fx)."""
    path = plant_fmus["Vehicle"]
    p = params(path)
    p["mu"] = mu
    m = p["m"]
    s = open_fmu(path, vx0=20.0)
    s.set(mu=mu, Fx=fx)
    rows = []
    for _ in range(100):
        vx, ax = s.get("vx", "ax")
        f_res = 0.5 * p["rho_air"] * p["CdA"] * vx * abs(vx) + p["Crr"] * m * G * math.tanh(
            vx / 0.1
        )
        assert ax * m + f_res == pytest.approx(math.copysign(mu * m * G, fx), rel=1e-12)
        s.step(0.01)
        rows.append(s.get1("vx"))
    sol = solve_ivp(
        vehicle_rhs(p, 0.0, fx),
        (0.0, 1.0),
        [0.0, 0.0, 0.0, 20.0, 0.0, 0.0],
        method="DOP853",
        t_eval=np.arange(1, 101) * 0.01,
        rtol=1e-11,
        atol=1e-12,
    )
    assert np.max(np.abs(np.array(rows) - sol.y[3])) < 1e-8
    assert abs(rows[-1] - 20.0) < 1.1 * mu * G  # unclipped, 20 kN would change vx by 12.7 m/s


def test_sign_conventions_left_steer_turns_left(plant_fmus, open_fmu):
    s = open_fmu(plant_fmus["Vehicle"], vx0=20.0)
    s.set(delta=0.02)
    for _ in range(100):
        s.step(0.01)
    y, psi, r, ay, fyf, fyr, alpha_f = s.get("y", "psi", "r", "ay", "Fyf", "Fyr", "alpha_f")
    assert y > 0 and psi > 0 and r > 0 and ay > 0 and fyf > 0 and fyr > 0 and alpha_f > 0


def test_low_speed_and_braking_to_standstill_stay_finite(plant_fmus, open_fmu):
    s = open_fmu(plant_fmus["Vehicle"], vx0=3.0, r0=0.3, vy0=0.2)
    s.set(delta=0.3, Fx=-3000.0)
    rows = []
    for _ in range(600):  # brakes to standstill in ~1.5 s, then 4.5 s standing with full brake
        s.step(0.01)
        rows.append(s.get("x", "y", "psi", "vx", "vy", "r", "ax", "ay", "Fyf"))
    arr = np.array(rows)
    assert np.all(np.isfinite(arr))
    assert np.all(arr[:, 3] >= 0.0)  # no reverse driving when braking
    vx, vy, r = arr[-1, 3:6]
    assert vx == 0.0 and abs(vy) < 1e-3 and abs(r) < 1e-3  # standstill: lateral motion died out
    x_end = arr[-1, 0]
    assert np.all(np.abs(arr[-100:, 0] - x_end) < 1e-6)  # it stays where it stopped
