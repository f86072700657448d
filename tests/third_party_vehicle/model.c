/*
 * A stand-in for a third-party vehicle FMU, used to test swapping the plant: a LINEAR
 * single-track model (linear tyres, no friction limit, no resistances) whose variables do NOT
 * carry scmil's canonical names, so it only fits the loop through a port map
 * (tests/third_party_vehicle/portmap.toml). Semi-implicit Euler at a fixed 0.25 ms sub-step
 * as a co-simulation FMU; as a Model Exchange FMU the importer integrates the same ODE.
 */
#include <math.h>

#include "scmil_model.h"
#include "variables.h"

typedef struct {
    double px, py, yaw, u, v, w; /* pose, longitudinal / lateral speed, yaw rate */
} TpState;

const size_t scmil_model_state_size = sizeof(TpState);

/* Lateral forces of the linear tyres and the resulting body accelerations. */
static void forces(const double *p, const TpState *s, double *fyf, double *fyr) {
    const double u = fmax(s->u, 1.0);
    *fyf = p[VR_c_front] * (p[VR_steer_angle] - (s->v + p[VR_a_front] * s->w) / u);
    *fyr = p[VR_c_rear] * (-(s->v - p[VR_b_rear] * s->w) / u);
}

static void outputs(ScmilContext *ctx) {
    double *p = ctx->v;
    const TpState *s = (const TpState *)ctx->state;
    double fyf, fyr;
    forces(p, s, &fyf, &fyr);
    const double d = p[VR_steer_angle];
    const double vdot = (fyf * cos(d) + fyr) / p[VR_mass] - s->u * s->w;
    p[VR_pos_x] = s->px;
    p[VR_pos_y] = s->py;
    p[VR_heading] = s->yaw;
    p[VR_speed] = s->u;
    p[VR_lat_speed] = s->v;
    p[VR_yaw_rate] = s->w;
    p[VR_lat_acc] = vdot + s->u * s->w;
    p[VR_front_force] = fyf;
}

int scmil_model_initialize(ScmilContext *ctx, double t0) {
    (void)t0;
    TpState *s = (TpState *)ctx->state;
    const double *p = ctx->v;
    *s = (TpState){p[VR_x_init], p[VR_y_init], p[VR_yaw_init], p[VR_speed_init], 0.0, 0.0};
    outputs(ctx);
    return 0;
}

int scmil_model_update_outputs(ScmilContext *ctx) {
    outputs(ctx);
    return 0;
}

int scmil_model_do_step(ScmilContext *ctx, double t, double h) {
    (void)t;
    TpState *s = (TpState *)ctx->state;
    const double *p = ctx->v;
    const long n = (long)ceil(h / 0.00025 - 1e-9);
    const double dt = h / (double)(n > 0 ? n : 1);
    for (long i = 0; i < n; i++) {
        double fyf, fyr;
        forces(p, s, &fyf, &fyr);
        const double d = p[VR_steer_angle];
        s->u += dt * ((p[VR_drive_force] - fyf * sin(d)) / p[VR_mass] + s->v * s->w);
        s->v += dt * ((fyf * cos(d) + fyr) / p[VR_mass] - s->u * s->w);
        s->w += dt * (p[VR_a_front] * fyf * cos(d) - p[VR_b_rear] * fyr) / p[VR_inertia];
        s->yaw += dt * s->w;
        s->px += dt * (s->u * cos(s->yaw) - s->v * sin(s->yaw));
        s->py += dt * (s->u * sin(s->yaw) + s->v * cos(s->yaw));
    }
    outputs(ctx);
    return 0;
}

/* ---- Model Exchange ---- */

int scmil_model_get_states(ScmilContext *ctx, double *x) {
    const TpState *s = (const TpState *)ctx->state;
    x[0] = s->px, x[1] = s->py, x[2] = s->yaw, x[3] = s->u, x[4] = s->v, x[5] = s->w;
    return 0;
}

int scmil_model_set_states(ScmilContext *ctx, const double *x) {
    *(TpState *)ctx->state = (TpState){x[0], x[1], x[2], x[3], x[4], x[5]};
    return 0;
}

int scmil_model_derivatives(ScmilContext *ctx, double t, double *dx) {
    (void)t;
    const TpState *s = (const TpState *)ctx->state;
    const double *p = ctx->v;
    double fyf, fyr;
    forces(p, s, &fyf, &fyr);
    const double d = p[VR_steer_angle];
    dx[0] = s->u * cos(s->yaw) - s->v * sin(s->yaw);
    dx[1] = s->u * sin(s->yaw) + s->v * cos(s->yaw);
    dx[2] = s->w;
    dx[3] = (p[VR_drive_force] - fyf * sin(d)) / p[VR_mass] + s->v * s->w;
    dx[4] = (fyf * cos(d) + fyr) / p[VR_mass] - s->u * s->w;
    dx[5] = (p[VR_a_front] * fyf * cos(d) - p[VR_b_rear] * fyr) / p[VR_inertia];
    return 0;
}
