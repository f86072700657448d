/*
 * Steering: one rotational degree of freedom (steering wheel + column) driven by
 * the driver torque and the saturated assist torque against damping, optional
 * Coulomb friction and the self-aligning torque of the front tyres. Rigid ratio
 * to the road-wheel angle, end stops at +-theta_max. Equations in README.md.
 */
#include <math.h>

#include "scmil_model.h"
#include "variables.h"

typedef struct {
    double theta, omega;
} SteeringState;

const size_t scmil_model_state_size = sizeof(SteeringState);

static double assist_applied(const double *v) {
    const double lim = v[VR_T_assist_max];
    return fmin(lim, fmax(-lim, v[VR_T_assist]));
}

/* Positive Fyf (to the left) acts behind the steering axis and turns the wheels back to the
 * right: the aligning torque opposes a left steer that produced it. */
static double align_torque(const double *v) { return -v[VR_trail] * v[VR_Fyf] / v[VR_ratio]; }

static double omega_dot(const double *v, double omega) {
    const double T = v[VR_T_driver] + assist_applied(v) + align_torque(v);
    const double fric = v[VR_T_fric] * tanh(omega / v[VR_omega_fric]);
    return (T - v[VR_B] * omega - fric) / v[VR_J];
}

/* End stop: the wheel cannot turn past +-theta_max; hitting it stops the outward motion. */
static void end_stop(const double *v, SteeringState *s) {
    const double lim = v[VR_theta_max];
    if (s->theta > lim) {
        s->theta = lim;
        if (s->omega > 0.0) s->omega = 0.0;
    } else if (s->theta < -lim) {
        s->theta = -lim;
        if (s->omega < 0.0) s->omega = 0.0;
    }
}

static void write_outputs(ScmilContext *ctx) {
    double *v = ctx->v;
    const SteeringState *s = (const SteeringState *)ctx->state;
    v[VR_theta] = s->theta;
    v[VR_omega] = s->omega;
    v[VR_delta] = s->theta / v[VR_ratio];
    v[VR_T_assist_applied] = assist_applied(v);
    v[VR_T_align] = align_torque(v);
}

int scmil_model_initialize(ScmilContext *ctx, double t0) {
    (void)t0;
    SteeringState *s = (SteeringState *)ctx->state;
    const double *v = ctx->v;
    if (fabs(v[VR_theta0]) > v[VR_theta_max]) {
        scmil_log_error(ctx, "Steering: theta0 = %g is beyond the end stop theta_max = %g", v[VR_theta0],
                        v[VR_theta_max]);
        return 1;
    }
    s->theta = v[VR_theta0];
    s->omega = v[VR_omega0];
    write_outputs(ctx);
    return 0;
}

int scmil_model_update_outputs(ScmilContext *ctx) {
    write_outputs(ctx);
    return 0;
}

int scmil_model_do_step(ScmilContext *ctx, double t, double h) {
    (void)t;
    SteeringState *s = (SteeringState *)ctx->state;
    const double *v = ctx->v;
    const long n = (long)ceil(h / v[VR_h_int] - 1e-9);
    const long steps = n > 0 ? n : 1;
    const double dt = h / (double)steps;

    for (long i = 0; i < steps; i++) {
        /* RK4 on (theta, omega); the torques are constant over the step except friction/damping. */
        const double w0 = s->omega;
        const double a1 = omega_dot(v, w0);
        const double w1 = w0 + 0.5 * dt * a1;
        const double a2 = omega_dot(v, w1);
        const double w2 = w0 + 0.5 * dt * a2;
        const double a3 = omega_dot(v, w2);
        const double w3 = w0 + dt * a3;
        const double a4 = omega_dot(v, w3);
        s->theta += dt / 6.0 * (w0 + 2.0 * w1 + 2.0 * w2 + w3);
        s->omega += dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4);
        end_stop(v, s);
        if (!isfinite(s->theta) || !isfinite(s->omega)) {
            scmil_log_error(ctx, "Steering: state became non-finite at t = %.9g", t + (double)(i + 1) * dt);
            return 1;
        }
    }
    write_outputs(ctx);
    return 0;
}
