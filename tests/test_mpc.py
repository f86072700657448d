"""MPC of the shared controller against independent references (numpy/scipy re-implementations)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sl
from scipy.optimize import lsq_linear

from controller import fuzzy, prediction_model, step
from controller.params import MODEL_KEYS, load_params
from controller.reference import ControllerReference

P = load_params()
#: the reference stepped at h = Ts_mpc: every call is an MPC step (the FMU's 1 kHz LoHA loop in
#: between is tested in test_loha_torque_is_paper_equation_1 and test_controller_fmu.py)
N, TS, DT = P.N, P.Ts, P.Ts_mpc


def np_continuous(vx: float, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """Second implementation of the prediction model, written from the equations."""
    v = max(vx, p["vx_min"])
    m, Iz, lf, lr, Cf, Cr = (p[k] for k in ("m", "Iz", "lf", "lr", "Cf", "Cr"))
    J, B, ratio, trail = (p[k] for k in ("J", "B", "ratio", "trail"))
    # d/dx of Fyf, Fyr over x = [vy, r, e_y, e_psi, theta, omega]
    dFf = np.array([-Cf / v, -Cf * lf / v, 0, 0, Cf / ratio, 0])
    dFr = np.array([-Cr / v, Cr * lr / v, 0, 0, 0, 0])
    A = np.zeros((6, 6))
    A[0] = (dFf + dFr) / m
    A[0, 1] -= v
    A[1] = (lf * dFf - lr * dFr) / Iz
    A[2, 0], A[2, 3] = 1.0, v
    A[3, 1] = 1.0
    A[4, 5] = 1.0
    A[5] = -trail / ratio * dFf / J
    A[5, 5] -= B / J
    Bw = np.zeros((6, 3))
    Bw[5, 0] = Bw[5, 1] = 1 / J
    Bw[3, 2] = -v
    return A, Bw


def np_discrete(vx: float, p: dict) -> tuple[np.ndarray, np.ndarray]:
    A, Bw = np_continuous(vx, p)
    M = np.zeros((9, 9))
    M[:6, :6], M[:6, 6:] = A, Bw
    E = sl.expm(M * TS)
    return E[:6, :6], E[:6, 6:]


def np_steady_torque(vx: float, kappa: float, p: dict) -> float:
    """Assist torque holding the linear model in steady cornering (r = v kappa, no driver):
    solve dvy/dt = dr/dt = domega/dt = 0 for (vy, theta, T) with omega = 0 and
    e_psi = -vy/v (so that de_y/dt = 0)."""
    v = max(vx, p["vx_min"])
    A, Bw = np_continuous(vx, p)
    r = v * kappa
    # unknowns q = (vy, theta, T); x = [vy, r, e_y, e_psi, theta, omega]
    M = np.zeros((3, 3))
    rhs = np.zeros(3)
    for row, i in enumerate((0, 1, 5)):
        M[row, 0] = A[i, 0] - A[i, 3] / v
        M[row, 1] = A[i, 4]
        M[row, 2] = Bw[i, 0]
        rhs[row] = -(A[i, 1] * r + Bw[i, 2] * kappa)
    return float(np.linalg.solve(M, rhs)[2])


def np_least_squares(x0, kap, T_d, T_prev, vx, p, w):
    """The horizon cost as ||M U - b||^2 (independent dense condensing by simulation)."""
    Ad, Bd = np_discrete(vx, p)
    v = max(vx, p["vx_min"])
    sw = np.sqrt([w["w_ey"], w["w_epsi"], w["w_vy"], w["w_r"], w["w_omega"]])
    rows_M, rows_b = [], []
    # x_k = Phi_k x0 + Gam_k U + c_k
    Gam = np.zeros((6, N))
    c = np.array(x0, float)
    for k in range(N):
        kbar = 0.5 * (kap[k] + kap[k + 1])
        Gam = Ad @ Gam
        Gam[:, k] += Bd[:, 0]
        c = Ad @ c + Bd[:, 1] * T_d + Bd[:, 2] * kbar
        sel = [2, 3, 0, 1, 5]
        off = np.zeros(5)
        off[3] = -v * kbar
        rows_M.append(sw[:, None] * Gam[sel])
        rows_b.append(-sw * (c[sel] + off))
    T_ff = [np_steady_torque(vx, 0.5 * (kap[k] + kap[k + 1]), p) for k in range(N)]
    rows_M.append(np.sqrt(w["w_T"]) * np.eye(N))
    rows_b.append(np.sqrt(w["w_T"]) * np.array(T_ff))
    D = np.eye(N) - np.eye(N, k=-1)
    e0 = np.zeros(N)
    e0[0] = T_prev
    rows_M.append(np.sqrt(w["w_dT"]) * D)
    rows_b.append(np.sqrt(w["w_dT"]) * e0)
    return np.vstack(rows_M), np.concatenate(rows_b)


def inputs(e_y=0.0, e_psi=0.0, vx=20.0, kappa=0.0, T_driver=0.0, ttc=100.0, kappa_slope=0.0,
           **kw) -> dict:
    u = {n: 0.0 for n in step.input_names(N)}
    u.update(e_y=e_y, e_psi=e_psi, vx=vx, kappa=kappa, T_driver=T_driver, ttc_left=ttc)
    for k in range(1, N + 1):
        u[f"kappa_preview_{k}"] = kappa + kappa_slope * k
    u.update(kw)
    return u


@pytest.fixture(scope="module")
def fns() -> step.ControllerFunctions:
    return step.build(P, fuzzy.load_arbitration())


@pytest.mark.parametrize("vx", [0.5, 3.0, 8.0, 20.0, 45.0])
def test_discretisation_matches_scipy_expm(vx: float) -> None:
    p = {k: ca.SX.sym(k) for k in MODEL_KEYS}
    v = ca.SX.sym("vx")
    Ad, Bd = prediction_model.discrete(v, p, TS)
    f = ca.Function("f", [v, *p.values()], [Ad, Bd])
    ad, bd = (np.array(x) for x in f(vx, *P.model.values()))
    ad_ref, bd_ref = np_discrete(vx, P.model)
    # truncation of the scaled Taylor series is ~1e-13 relative; 1e-10 leaves margin
    np.testing.assert_allclose(ad, ad_ref, rtol=0, atol=1e-10 * max(1, np.abs(ad_ref).max()))
    np.testing.assert_allclose(bd, bd_ref, rtol=0, atol=1e-10 * max(1, np.abs(bd_ref).max()))


def _qp_case(ref: ControllerReference, u: dict, T_prev: float) -> tuple[np.ndarray, np.ndarray]:
    lay = step.StateLayout(N)
    ref.initialize(u)
    ref.s[lay.index("T_prev")] = T_prev
    ref.s[lay.index("losa_prev")] = 1.0
    kap = [u["kappa"]] + [u[f"kappa_preview_{k}"] for k in range(1, N + 1)]
    x0 = [u[n] for n in prediction_model.STATE_NAMES]
    w = {k: ref.p[step.PARAM_NAMES.index(k)] for k in step.PARAM_NAMES}
    M, b = np_least_squares(x0, kap, u["T_driver"], T_prev, u["vx"], P.model, w)
    return M, b


CASES = [
    dict(e_y=0.05, e_psi=0.002, vx=20.0, kappa=1 / 500, T_driver=0.5),
    dict(e_y=-0.1, e_psi=-0.01, vx=12.0, kappa=-1 / 200, vy=0.05, r=-0.05, theta=-0.05),
    dict(e_y=0.0, vx=20.0, kappa=0.0, kappa_slope=1 / 500 / 10),  # entering a curve
    dict(e_y=0.02, vx=30.0, kappa=0.0, omega=0.1, T_driver=-1.0),
]


@pytest.mark.parametrize("case", CASES)
def test_unconstrained_solution_equals_dense_least_squares(fns, case) -> None:
    ref = ControllerReference(functions=fns)
    ref.set_parameter("dT_max", 1e4)  # rate bounds far away: the QP is unconstrained
    u = inputs(**case)
    M, b = _qp_case(ref, u, T_prev=0.3)
    U_ref = np.linalg.lstsq(M, b, rcond=None)[0]
    y = ref.step(u, DT)
    U = np.array(ref.last_qp["sol"]["x"]).ravel()
    assert np.abs(U).max() < 0.9 * P.tunable["T_max"]  # really inactive
    assert y["mpc_status"] == 0 and ref.last_qp["stats"]["success"]
    np.testing.assert_allclose(U, U_ref, rtol=0, atol=1e-6)
    assert y["T_mpc"] == pytest.approx(U_ref[0], abs=1e-6)
    # theta_ref = theta one MPC step ahead under the plan the MPC makes without the driver, for
    # the wheel at rest at its current angle (omega = 0: no feedback of the wheel's own rate)
    u0 = {**u, "T_driver": 0.0, "omega": 0.0}
    M0, b0 = _qp_case(ref, u0, T_prev=0.3)
    U0 = np.clip(np.linalg.lstsq(M0, b0, rcond=None)[0], -15, 15)
    Ad, Bd = np_discrete(u["vx"], P.model)
    x1 = Ad @ [u0[n] for n in prediction_model.STATE_NAMES] + Bd @ [
        U0[0], 0.0, 0.5 * (u["kappa"] + u["kappa_preview_1"])]
    assert y["theta_ref"] == pytest.approx(x1[4], abs=1e-8)


@pytest.mark.parametrize("vx,kappa", [(20.0, 1 / 500), (10.0, -1 / 100), (35.0, 1 / 1000)])
def test_feedforward_torque_is_the_models_steady_state(vx, kappa) -> None:
    p = {k: ca.SX.sym(k) for k in MODEL_KEYS}
    f = ca.Function("f", list(p.values()), [step.feedforward_torque(p, vx, kappa)])
    assert float(f(*P.model.values())) == pytest.approx(np_steady_torque(vx, kappa, P.model),
                                                        rel=1e-10)


def test_torque_bound_active_matches_bounded_least_squares(fns) -> None:
    ref = ControllerReference(functions=fns)
    ref.set_parameter("dT_max", 1e4)
    ref.set_parameter("w_T", 0.002)  # a stiff MPC, so that the optimum is beyond the bound
    u = inputs(e_y=-1.2, e_psi=-0.05, vx=20.0, kappa=1 / 150)
    M, b = _qp_case(ref, u, T_prev=0.0)
    T_max = P.tunable["T_max"]
    free = np.linalg.lstsq(M, b, rcond=None)[0]
    assert np.abs(free).max() > T_max  # the unconstrained optimum violates the bound
    bounded = lsq_linear(M, b, bounds=(-T_max, T_max), method="bvls", tol=1e-14).x
    y = ref.step(u, DT)
    U = np.array(ref.last_qp["sol"]["x"]).ravel()
    assert y["mpc_status"] == 0
    assert np.isclose(np.abs(U).max(), T_max, atol=1e-9)  # bound active
    np.testing.assert_allclose(U, bounded, rtol=0, atol=1e-6)
    # the applied torque is the QP's first move, at the bound, shared by LoSA (eq. of
    # controller/step.py: LoSA T_mpc + T_loha, here 0.97 x 15 = 14.55 N m, inside the clip;
    # |T_assist| <= T_max alone could not fail, the output is saturated at T_max)
    assert y["T_mpc"] == pytest.approx(U[0], abs=1e-9) and abs(U[0]) == pytest.approx(T_max)
    assert y["T_assist"] == pytest.approx(y["LoSA"] * y["T_mpc"] + y["T_loha"], abs=1e-12)
    assert 0.5 < y["LoSA"] < 1.0  # so the composition is tested, not T_mpc passed through


def test_rate_bound_limits_first_move(fns) -> None:
    ref = ControllerReference(functions=fns)
    ref.set_parameter("w_T", 0.002)
    u = inputs(e_y=-0.8, vx=20.0)
    ref.initialize(u)
    T_prev = 0.0
    for _ in range(5):
        y = ref.step(u, DT)
        assert y["mpc_status"] == 0
        assert abs(y["T_mpc"] - T_prev) <= P.tunable["dT_max"] * DT + 1e-9
        T_prev = y["T_mpc"]
    # a large error keeps pushing at the full rate
    assert T_prev == pytest.approx(5 * P.tunable["dT_max"] * DT, abs=1e-6)
    U = np.array(ref.last_qp["sol"]["x"]).ravel()
    assert np.all(np.abs(np.diff(U)) <= P.tunable["dT_max"] * TS + 1e-9)


def test_iteration_limit_failure_uses_shifted_plan_then_ramps(fns) -> None:
    """Forced failure: the same QP with qrqp limited to 1 iteration cannot meet active bounds."""
    ok = ControllerReference(functions=fns)
    ok.set_parameter("w_T", 0.002)
    u0 = inputs(e_y=0.3, vx=20.0, kappa=1 / 300)
    ok.initialize(u0)
    for _ in range(30):
        ok.step(u0, DT)
    weak = step.build(P, fuzzy.load_arbitration(), qp_max_iter=1)
    bad = ControllerReference(functions=weak)
    bad.p, bad.s = ok.p.copy(), ok.s.copy()
    lay = step.StateLayout(N)
    plan = bad.s[:N].copy()
    u = inputs(e_y=-1.5, e_psi=-0.1, vx=20.0, kappa=1 / 300)  # many bounds become active
    y = bad.step(u, DT)
    assert not bad.last_qp["stats"]["success"]
    assert y["mpc_status"] == step.STATUS_HOLD
    a = DT / TS
    assert y["T_mpc"] == pytest.approx((1 - a) * plan[0] + a * plan[1], abs=1e-12)
    n_hold = int(round(P.tunable["fallback_hold"] / DT))
    statuses, torques = [y["mpc_status"]], [y["T_mpc"]]
    for _ in range(n_hold + 60):
        y = bad.step(u, DT)
        assert all(np.isfinite(list(y.values())))
        statuses.append(y["mpc_status"])
        torques.append(y["T_mpc"])
    assert statuses[n_hold - 1] == step.STATUS_HOLD and statuses[n_hold] == step.STATUS_RAMP
    assert statuses[-1] == step.STATUS_RAMP
    ramp = np.abs(np.diff(torques[n_hold + 1:]))
    assert ramp.max() <= P.tunable["fallback_ramp"] * DT + 1e-12
    assert torques[-1] == 0.0  # ramped all the way down
    # recovery: a working solver clears the fallback on the next step
    ok.s = bad.s.copy()
    assert ok.step(u, DT)["mpc_status"] == 0
    assert ok.s[lay.index("fail_time")] == 0.0


def test_infeasible_bounds_are_a_failure_not_nan(fns) -> None:
    """T_max retuned below |T_prev| with no rate allowance: no feasible first move."""
    ref = ControllerReference(functions=fns)
    ref.set_parameter("w_T", 0.002)
    u = inputs(e_y=0.4, vx=20.0)
    ref.initialize(u)
    for _ in range(20):
        y = ref.step(u, DT)
    assert abs(y["T_mpc"]) > 2.0
    ref.set_parameter("dT_max", 0.0)
    ref.set_parameter("T_max", 1.0)
    y = ref.step(u, DT)
    assert y["mpc_status"] != 0
    assert all(np.isfinite(list(y.values())))
    assert abs(y["T_assist"]) <= 1.0 + 1e-12


def test_post_treats_nan_solution_as_failure(fns) -> None:
    ref = ControllerReference(functions=fns)
    u = inputs(e_y=0.2)
    ref.initialize(u)
    ref.step(u, DT)
    uv = np.array([u[n] for n in ref.input_names])
    nan = np.full(N, np.nan)
    res = fns.post(u=uv, dt=DT, p=ref.p, s=ref.s, aux=np.zeros(1), U=nan, qp_ok=1.0)
    y = np.array(res["y"]).ravel()
    s_next = np.array(res["s_next"]).ravel()
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(s_next))
    assert y[step.OUTPUT_NAMES.index("mpc_status")] == step.STATUS_HOLD


def test_controller_disabled_outputs_zero_torque(fns) -> None:
    ref = ControllerReference(functions=fns)
    ref.set_parameter("controller_enabled", 0)
    u = inputs(e_y=0.5, T_driver=2.0)
    ref.initialize(u)
    for _ in range(5):
        y = ref.step(u, DT)
    assert y["T_assist"] == 0.0 and y["T_mpc"] == 0.0 and y["T_loha"] == 0.0
    assert 0.0 <= y["LoSA"] <= 1.0


def test_loha_torque_is_paper_equation_1(fns) -> None:
    ref = ControllerReference(functions=fns)
    u = inputs(e_y=0.5, T_driver=3.0, ttc=1.0, theta=0.2, omega=0.3, e_psi=0.02)
    ref.initialize(u)
    y = ref.step(u, DT)
    pm = P.model
    K = pm["trail"] * pm["Cf"] / pm["ratio"] ** 2
    K_loha = y["LoHA"] * P.tunable["K_max"]
    B_eq = pm["B"] * np.sqrt((K + K_loha) / K)
    B_add = B_eq - pm["B"] + y["LoHA"] * P.tunable["B_loha"]
    assert y["LoHA"] > 0.4
    expected = K_loha * (y["theta_ref"] - u["theta"]) - B_add * u["omega"]
    assert y["T_loha"] == pytest.approx(expected, abs=1e-12)
    assert y["T_assist"] == pytest.approx(
        np.clip(y["LoSA"] * y["T_mpc"] + y["T_loha"], -15, 15), abs=1e-12)
    # the 1 kHz loop between MPC steps: same law on the fresh wheel angle and rate, with the
    # held LoHA, LoSA, T_mpc and theta_ref
    ref2 = ControllerReference(functions=fns)
    ref2.initialize(u)
    y1 = ref2.step(u, P.Ts_ctrl)  # an MPC step (the first)
    assert not ref2.mpc_due()
    u2 = {**u, "theta": 0.25, "omega": -0.4}
    y2 = ref2.step(u2, P.Ts_ctrl)
    for n in ("LoHA", "LoSA", "T_mpc", "theta_ref", "mpc_status", "mpc_iterations"):
        assert y2[n] == y1[n], n
    K2 = y1["LoHA"] * P.tunable["K_max"]
    B2 = pm["B"] * np.sqrt((K + K2) / K) - pm["B"] + y1["LoHA"] * P.tunable["B_loha"]
    assert y2["T_loha"] == pytest.approx(K2 * (y1["theta_ref"] - 0.25) + B2 * 0.4, abs=1e-12)
    assert y2["T_assist"] == pytest.approx(
        np.clip(y1["LoSA"] * y1["T_mpc"] + y2["T_loha"], -15, 15), abs=1e-12)
    k = round(P.Ts_mpc / P.Ts_ctrl)
    for _ in range(k - 2):
        assert not ref2.mpc_due()
        ref2.step(u2, P.Ts_ctrl)
    assert ref2.mpc_due()  # the MPC again Ts_mpc after the first one


def test_bad_params_file_is_a_clear_error(tmp_path) -> None:
    text = P.source.read_text().replace("N = 20", "N = 1")
    bad = tmp_path / "params.toml"
    bad.write_text(text)
    with pytest.raises(ValueError, match=r"params.toml: \[structure\] N"):
        load_params(bad)
    bad.write_text(P.source.read_text().replace("w_ey = ", "w_eyy = "))
    with pytest.raises(ValueError, match=r"\[tunable\] missing \['w_ey'\]"):
        load_params(bad)
