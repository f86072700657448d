/*
 * Vehicle: nonlinear single-track (bicycle) model with longitudinal speed as a
 * state and Pacejka magic-formula lateral tyres per axle (equations, sign
 * conventions and parameter sources in README.md). Fixed-step RK4 inside doStep.
 */
#include <math.h>

#include "scmil_model.h"
#include "variables.h"

enum { SX, SY, SPSI, SVX, SVY, SR, NS };
static const char *const STATE_NAMES[NS] = {"x", "y", "psi", "vx", "vy", "r"};

typedef struct {
    double s[NS]; /* x, y, psi, vx, vy, r */
} VehicleState;

const size_t scmil_model_state_size = sizeof(VehicleState);

/* Everything the right-hand side computes, so outputs match the derivatives exactly. */
typedef struct {
    double ds[NS];
    double Fyf, Fyr, alpha_f, alpha_r, ax, ay, beta;
} Eval;

/* Simplified magic formula: Fy = D sin(C atan(Bα - E(Bα - atan Bα))), D = μ Fz, B = Cα / (C D),
 * so that the slope at α = 0 is the cornering stiffness Cα whatever μ is. */
static double magic_formula(double alpha, double c_alpha, double C, double E, double D) {
    if (D <= 0.0) return 0.0;
    double B = c_alpha / (C * D);
    double x = B * alpha;
    return D * sin(C * atan(x - E * (x - atan(x))));
}

static void rhs(const double *v, const double *s, double delta, double Fx, Eval *e) {
    const double m = v[VR_m], Iz = v[VR_Iz], lf = v[VR_lf], lr = v[VR_lr];
    const double L = lf + lr, g = v[VR_g], mu = v[VR_mu];
    const double v_low = v[VR_v_low];
    /* The state domain is vx >= 0 (no reverse gear); RK4 stages may probe slightly below. */
    const double psi = s[SPSI], vx = fmax(s[SVX], 0.0), vy = s[SVY], r = s[SR];

    /* Low-speed guard: no division by a vanishing vx, and the tyres stop generating force at
     * standstill where vy and r relax to zero instead (see README). */
    const double v_eff = fmax(vx, v_low);
    const double w = fmin(1.0, fmax(0.0, vx / v_low));

    e->alpha_f = delta - atan2(vy + lf * r, v_eff);
    e->alpha_r = -atan2(vy - lr * r, v_eff);
    e->beta = atan2(vy, v_eff);
    const double Fzf = m * g * lr / L, Fzr = m * g * lf / L; /* static axle loads */
    e->Fyf = w * magic_formula(e->alpha_f, v[VR_Cf], v[VR_C_tyre], v[VR_E_tyre], mu * Fzf);
    e->Fyr = w * magic_formula(e->alpha_r, v[VR_Cr], v[VR_C_tyre], v[VR_E_tyre], mu * Fzr);

    const double F_drag = 0.5 * v[VR_rho_air] * v[VR_CdA] * vx * fabs(vx);
    const double F_roll = v[VR_Crr] * m * g * tanh(vx / 0.1); /* smooth sign: 0 at standstill */
    const double cd = cos(delta), sd = sin(delta);
    const double relax = (1.0 - w) / v[VR_tau_stop];

    /* Friction limit on the longitudinal wheel force too (the tyres transmit at most mu m g). */
    const double Fx_max = mu * m * g;
    const double Fx_eff = fmin(fmax(Fx, -Fx_max), Fx_max);

    e->ax = (Fx_eff - e->Fyf * sd - F_drag - F_roll) / m;
    e->ay = (e->Fyf * cd + e->Fyr) / m - relax * vy;
    e->ds[SX] = vx * cos(psi) - vy * sin(psi);
    e->ds[SY] = vx * sin(psi) + vy * cos(psi);
    e->ds[SPSI] = r;
    e->ds[SVX] = e->ax + vy * r;
    if (vx <= 0.0 && e->ds[SVX] < 0.0) {
        /* Standing still with more braking/resistance than drive: the brakes hold the car. */
        e->ds[SVX] = 0.0;
        e->ax = -vy * r;
    }
    e->ds[SVY] = e->ay - vx * r;
    e->ds[SR] = (lf * e->Fyf * cd - lr * e->Fyr) / Iz - relax * r;
}

static void write_outputs(ScmilContext *ctx, const double *s) {
    double *v = ctx->v;
    Eval e;
    rhs(v, s, v[VR_delta], v[VR_Fx], &e);
    v[VR_x] = s[SX];
    v[VR_y] = s[SY];
    v[VR_psi] = s[SPSI];
    v[VR_vx] = s[SVX];
    v[VR_vy] = s[SVY];
    v[VR_r] = s[SR];
    v[VR_ax] = e.ax;
    v[VR_ay] = e.ay;
    v[VR_Fyf] = e.Fyf;
    v[VR_Fyr] = e.Fyr;
    v[VR_alpha_f] = e.alpha_f;
    v[VR_alpha_r] = e.alpha_r;
    v[VR_beta] = e.beta;
}

int scmil_model_initialize(ScmilContext *ctx, double t0) {
    (void)t0;
    VehicleState *st = (VehicleState *)ctx->state;
    const double *v = ctx->v;
    st->s[SX] = v[VR_x0];
    st->s[SY] = v[VR_y0];
    st->s[SPSI] = v[VR_psi0];
    st->s[SVX] = v[VR_vx0];
    st->s[SVY] = v[VR_vy0];
    st->s[SR] = v[VR_r0];
    write_outputs(ctx, st->s);
    return 0;
}

int scmil_model_update_outputs(ScmilContext *ctx) {
    write_outputs(ctx, ((VehicleState *)ctx->state)->s);
    return 0;
}

int scmil_model_do_step(ScmilContext *ctx, double t, double h) {
    (void)t;
    VehicleState *st = (VehicleState *)ctx->state;
    const double *v = ctx->v;
    const double delta = v[VR_delta], Fx = v[VR_Fx];
    const long n = (long)ceil(h / v[VR_h_int] - 1e-9);
    const double dt = h / (double)(n > 0 ? n : 1);
    double *s = st->s, tmp[NS];
    Eval k1, k2, k3, k4;

    for (long i = 0; i < (n > 0 ? n : 1); i++) {
        rhs(v, s, delta, Fx, &k1);
        for (int j = 0; j < NS; j++) tmp[j] = s[j] + 0.5 * dt * k1.ds[j];
        rhs(v, tmp, delta, Fx, &k2);
        for (int j = 0; j < NS; j++) tmp[j] = s[j] + 0.5 * dt * k2.ds[j];
        rhs(v, tmp, delta, Fx, &k3);
        for (int j = 0; j < NS; j++) tmp[j] = s[j] + dt * k3.ds[j];
        rhs(v, tmp, delta, Fx, &k4);
        for (int j = 0; j < NS; j++)
            s[j] += dt / 6.0 * (k1.ds[j] + 2.0 * k2.ds[j] + 2.0 * k3.ds[j] + k4.ds[j]);
        /* No reverse gear: braking stops the car, it does not drive it backwards. */
        if (s[SVX] < 0.0) s[SVX] = 0.0;
        for (int j = 0; j < NS; j++) {
            if (!isfinite(s[j])) {
                scmil_log_error(ctx, "Vehicle: state %s became non-finite at t = %.9g", STATE_NAMES[j],
                                t + (double)(i + 1) * dt);
                return 1;
            }
        }
    }
    write_outputs(ctx, s);
    return 0;
}

/* ---- Model Exchange: the importer integrates the same right-hand side ---- */

int scmil_model_get_states(ScmilContext *ctx, double *x) {
    const VehicleState *st = (const VehicleState *)ctx->state;
    for (int j = 0; j < NS; j++) x[j] = st->s[j];
    return 0;
}

int scmil_model_set_states(ScmilContext *ctx, const double *x) {
    VehicleState *st = (VehicleState *)ctx->state;
    for (int j = 0; j < NS; j++) st->s[j] = x[j];
    return 0;
}

int scmil_model_derivatives(ScmilContext *ctx, double t, double *dx) {
    (void)t;
    const double *v = ctx->v;
    Eval e;
    rhs(v, ((const VehicleState *)ctx->state)->s, v[VR_delta], v[VR_Fx], &e);
    for (int j = 0; j < NS; j++) dx[j] = e.ds[j];
    return 0;
}
