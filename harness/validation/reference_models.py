"""Independent reference solutions of the plant models, for the toolchain validation.

The equations are written again here in Python from the models' documentation
(models/vehicle/README.md, models/steering/README.md, the variables.toml descriptions) and
integrated with scipy's adaptive DOP853 at tight tolerances, or solved in closed form where the
model is linear. Nothing is shared with the C sources or their fixed-step RK4, so agreement
checks the C implementation, its parameters and its integrator at once.

Inputs are piecewise constant (they change only at the given switch times), which is exactly
what an FMU sees when its inputs are set at communication points; each constant piece is
integrated separately so the adaptive solver never steps across a discontinuity.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from scipy.integrate import solve_ivp

# Default parameters as documented (variables.toml start values).
VEHICLE = dict(m=1573.0, Iz=2873.0, lf=1.1, lr=1.58, Cf=160000.0, Cr=160000.0, mu=1.0,
               C_tyre=1.3, E_tyre=-1.0, CdA=0.66, rho_air=1.225, Crr=0.012, g=9.81, v_low=1.0,
               tau_stop=0.2)
STEERING = dict(J=0.05, B=0.4, T_fric=0.0, omega_fric=0.01, ratio=15.0, trail=0.04,
                T_assist_max=15.0, theta_max=9.42)

VEHICLE_STATES = ("x", "y", "psi", "vx", "vy", "r")


def magic_formula(alpha: float, c_alpha: float, C: float, E: float, D: float) -> float:
    """Lateral force F = D sin(C atan(Bα − E(Bα − atan Bα))) with B = Cα/(C D) (slope Cα)."""
    if D <= 0.0:
        return 0.0
    b_alpha = c_alpha / (C * D) * alpha
    return D * math.sin(C * math.atan(b_alpha - E * (b_alpha - math.atan(b_alpha))))


def vehicle_forces(s: Sequence[float], delta: float, Fx: float, p: Mapping[str, float]
                   ) -> dict[str, float]:
    """Derivatives and outputs of the single-track model at state ``s`` (x, y, psi, vx, vy, r)."""
    _, _, psi, vx, vy, r = s
    L = p["lf"] + p["lr"]
    v_eff = max(vx, p["v_low"])
    w = min(1.0, max(0.0, vx / p["v_low"]))  # tyre forces fade out at standstill
    alpha_f = delta - math.atan2(vy + p["lf"] * r, v_eff)
    alpha_r = -math.atan2(vy - p["lr"] * r, v_eff)
    Fzf, Fzr = p["m"] * p["g"] * p["lr"] / L, p["m"] * p["g"] * p["lf"] / L
    Fyf = w * magic_formula(alpha_f, p["Cf"], p["C_tyre"], p["E_tyre"], p["mu"] * Fzf)
    Fyr = w * magic_formula(alpha_r, p["Cr"], p["C_tyre"], p["E_tyre"], p["mu"] * Fzr)
    drag = 0.5 * p["rho_air"] * p["CdA"] * vx * abs(vx)
    roll = p["Crr"] * p["m"] * p["g"] * math.tanh(vx / 0.1)
    relax = (1.0 - w) / p["tau_stop"]
    fx_max = p["mu"] * p["m"] * p["g"]  # the tyres transmit at most mu m g longitudinally
    ax = (min(max(Fx, -fx_max), fx_max) - Fyf * math.sin(delta) - drag - roll) / p["m"]
    ay = (Fyf * math.cos(delta) + Fyr) / p["m"] - relax * vy
    return {
        "dx": vx * math.cos(psi) - vy * math.sin(psi),
        "dy": vx * math.sin(psi) + vy * math.cos(psi),
        "dpsi": r,
        "dvx": ax + vy * r,
        "dvy": ay - vx * r,
        "dr": (p["lf"] * Fyf * math.cos(delta) - p["lr"] * Fyr) / p["Iz"] - relax * r,
        "ax": ax, "ay": ay, "Fyf": Fyf, "Fyr": Fyr, "alpha_f": alpha_f, "alpha_r": alpha_r,
    }


def _piecewise(rhs: Callable[[float, np.ndarray, dict[str, float]], np.ndarray],
               x0: np.ndarray, t: np.ndarray, schedule: Sequence[tuple[float, dict[str, float]]],
               rtol: float, atol: float) -> np.ndarray:
    """Integrate ``rhs`` over the sample times ``t`` with inputs switching per ``schedule``
    ([(t_switch, inputs)], first at t[0]); returns states at ``t`` (len(t) x n)."""
    out = np.empty((len(t), len(x0)))
    out[0] = x0
    x = np.asarray(x0, dtype=float)
    bounds = [s for s, _ in schedule] + [t[-1] + 1.0]
    for k, (t_a, u) in enumerate(schedule):
        t_b = min(bounds[k + 1], t[-1])
        if t_b <= t_a:
            continue
        mask = (t > t_a + 1e-12) & (t <= t_b + 1e-12)
        t_eval = np.minimum(t[mask], t_b)
        if not np.any(np.isclose(t_eval, t_b)):
            t_eval = np.append(t_eval, t_b)
        sol = solve_ivp(lambda tt, xx, u=u: rhs(tt, xx, u), (t_a, t_b), x, method="DOP853",
                        t_eval=t_eval, rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"reference integration failed on [{t_a}, {t_b}]: {sol.message}")
        out[mask] = sol.y.T[: int(mask.sum())]
        x = sol.y[:, -1]
    return out


def vehicle_reference(t: np.ndarray, schedule: Sequence[tuple[float, dict[str, float]]],
                      x0: Mapping[str, float], params: Mapping[str, float] | None = None
                      ) -> dict[str, np.ndarray]:
    """States and outputs (ay, Fyf, ...) of the vehicle at times ``t``.

    ``schedule``: [(t_switch, {"delta": ..., "Fx": ...})]; ``x0``: initial x, y, psi, vx, vy, r.
    """
    p = {**VEHICLE, **(params or {})}

    def rhs(_t: float, s: np.ndarray, u: dict[str, float]) -> np.ndarray:
        f = vehicle_forces(s, u["delta"], u["Fx"], p)
        return np.array([f["dx"], f["dy"], f["dpsi"], f["dvx"], f["dvy"], f["dr"]])

    s0 = np.array([x0.get(k, 0.0) for k in VEHICLE_STATES])
    states = _piecewise(rhs, s0, t, schedule, rtol=1e-11, atol=1e-11)
    out = {k: states[:, i] for i, k in enumerate(VEHICLE_STATES)}
    switch = np.array([s for s, _ in schedule])
    for name in ("ax", "ay", "Fyf"):
        out[name] = np.empty(len(t))
    for i, ti in enumerate(t):
        u = schedule[int(np.searchsorted(switch, ti + 1e-12, side="right")) - 1][1]
        f = vehicle_forces(states[i], u["delta"], u["Fx"], p)
        for name in ("ax", "ay", "Fyf"):
            out[name][i] = f[name]
    return out


def steering_assist(T_assist: float, p: Mapping[str, float]) -> float:
    return min(p["T_assist_max"], max(-p["T_assist_max"], T_assist))


def steering_reference(t: np.ndarray, schedule: Sequence[tuple[float, dict[str, float]]],
                       theta0: float = 0.0, omega0: float = 0.0,
                       params: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
    """theta, omega, delta of the column, J ω' = T_driver + sat(T_assist) − trail·Fyf/ratio
    − B ω − T_fric tanh(ω/ω_fric), integrated numerically (end stops not modelled: keep the
    test inside ±theta_max)."""
    p = {**STEERING, **(params or {})}

    def rhs(_t: float, s: np.ndarray, u: dict[str, float]) -> np.ndarray:
        torque = u["T_driver"] + steering_assist(u["T_assist"], p) - p["trail"] * u["Fyf"] / (
            p["ratio"])
        fric = p["T_fric"] * math.tanh(s[1] / p["omega_fric"])
        return np.array([s[1], (torque - p["B"] * s[1] - fric) / p["J"]])

    states = _piecewise(rhs, np.array([theta0, omega0]), t, schedule, rtol=1e-11, atol=1e-12)
    return {"theta": states[:, 0], "omega": states[:, 1], "delta": states[:, 0] / p["ratio"]}


def steering_closed_form(t: np.ndarray, t_on: float, torque: float,
                         params: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
    """Exact response of the linear column (no friction) at rest to a net torque step at t_on:
    ω = (T/B)(1 − e^{−τ/T_c}), θ = (T/B)(τ − T_c(1 − e^{−τ/T_c})), T_c = J/B, τ = t − t_on."""
    p = {**STEERING, **(params or {})}
    tau = np.clip(t - t_on, 0.0, None)
    tc = p["J"] / p["B"]
    decay = 1.0 - np.exp(-tau / tc)
    omega = torque / p["B"] * decay
    theta = torque / p["B"] * (tau - tc * decay)
    return {"theta": theta, "omega": omega, "delta": theta / p["ratio"]}
