"""The MPC's linear prediction model: dynamic single track + lane-keeping errors + steering column.

States ``x = [vy, r, e_y, e_psi, theta, omega]``; inputs ``w = [T, T_driver, kappa]`` (assist
torque = the decision variable; driver torque and road curvature = known disturbances). ISO 8855
signs: y, yaw, steering-wheel angle and torque positive to the left.

    delta = theta / ratio
    Fyf = Cf (delta - (vy + lf r)/vx)          Fyr = -Cr (vy - lr r)/vx      (linear tyres)
    m (dvy/dt + vx r) = Fyf + Fyr              Iz dr/dt = lf Fyf - lr Fyr
    de_y/dt = vy + vx e_psi                    de_psi/dt = r - vx kappa
    dtheta/dt = omega
    J domega/dt = T + T_driver - B omega - (trail/ratio) Fyf

``vx`` is a parameter of the model (clamped below at ``vx_min``); the exact zero-order-hold
discretisation over ``Ts`` is computed inside the expression graph (so inside the generated C)
by a scaled Taylor series of the augmented matrix exponential.
"""

from __future__ import annotations

import casadi as ca

NX = 6
NW = 3
STATE_NAMES = ("vy", "r", "e_y", "e_psi", "theta", "omega")
#: Taylor order and number of squarings of expm(M Ts): with ||M Ts / 2^S||_1 < ~0.6 over the
#: operating range (vx >= 3 m/s, Ts <= 0.1 s) the truncation error is below 1e-13 (tested).
TAYLOR_ORDER = 10
SQUARINGS = 7


def continuous(vx: ca.SX, p: dict[str, ca.SX]) -> tuple[ca.SX, ca.SX]:
    """Continuous-time matrices ``(A, Bw)`` with ``dx/dt = A x + Bw w`` at speed ``vx``."""
    v = ca.fmax(vx, p["vx_min"])
    m, Iz, lf, lr = p["m"], p["Iz"], p["lf"], p["lr"]
    Cf, Cr, J, B, ratio, trail = p["Cf"], p["Cr"], p["J"], p["B"], p["ratio"], p["trail"]
    # Fyf = fyf . x, Fyr = fyr . x  (row vectors over the states)
    fyf = ca.horzcat(-Cf / v, -Cf * lf / v, 0, 0, Cf / ratio, 0)
    fyr = ca.horzcat(-Cr / v, Cr * lr / v, 0, 0, 0, 0)

    def unit(i: int) -> ca.SX:
        e = ca.SX.zeros(1, NX)
        e[i] = 1
        return e

    rows = [
        (fyf + fyr) / m - v * unit(1),
        (lf * fyf - lr * fyr) / Iz,
        unit(0) + v * unit(3),
        unit(1),
        unit(5),
        (-B * unit(5) - (trail / ratio) * fyf) / J,
    ]
    A = ca.vertcat(*rows)
    Bw = ca.SX.zeros(NX, NW)
    Bw[5, 0] = 1 / J      # assist torque
    Bw[5, 1] = 1 / J      # driver torque
    Bw[3, 2] = -v         # curvature
    return A, Bw


def expm_taylor(M: ca.SX, order: int = TAYLOR_ORDER, squarings: int = SQUARINGS) -> ca.SX:
    """``expm(M)`` by scaling and squaring of a truncated Taylor series (code-generable)."""
    n = M.shape[0]
    Ms = M / (2.0**squarings)
    E = ca.SX.eye(n)
    term = ca.SX.eye(n)
    for k in range(1, order + 1):
        term = ca.mtimes(term, Ms) / k
        E = E + term
    for _ in range(squarings):
        E = ca.mtimes(E, E)
    return E


def discrete(vx: ca.SX, p: dict[str, ca.SX], Ts: float) -> tuple[ca.SX, ca.SX]:
    """Zero-order-hold discretisation ``x+ = Ad x + Bd w`` over ``Ts`` at speed ``vx``."""
    A, Bw = continuous(vx, p)
    M = ca.SX.zeros(NX + NW, NX + NW)
    M[:NX, :NX] = A
    M[:NX, NX:] = Bw
    E = expm_taylor(M * Ts)
    return E[:NX, :NX], E[:NX, NX:]
