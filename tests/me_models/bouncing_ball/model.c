/*
 * Bouncing ball with a time event, the test model of the harness's Model Exchange unit:
 * h' = v, v' = -g; state event when h reaches 0 falling (v -> -e v, h set to the smallest
 * positive double so that the indicator starts positive again); time event at t_kick
 * (v += dv_kick). Analytic event times in tests/test_fmi3_me.py.
 */
#include <float.h>

#include "scmil_model.h"
#include "variables.h"

typedef struct {
    double h, v;
    int kicked, bounces;
} Ball;

const size_t scmil_model_state_size = sizeof(Ball);

static void outputs(ScmilContext *ctx) {
    const Ball *b = (const Ball *)ctx->state;
    ctx->v[VR_h] = b->h;
    ctx->v[VR_v] = b->v;
    ctx->v[VR_bounces] = b->bounces;
}

int scmil_model_initialize(ScmilContext *ctx, double t0) {
    (void)t0;
    *(Ball *)ctx->state = (Ball){ctx->v[VR_h0], 0.0, 0, 0};
    outputs(ctx);
    return 0;
}

int scmil_model_update_outputs(ScmilContext *ctx) {
    outputs(ctx);
    return 0;
}

int scmil_model_get_states(ScmilContext *ctx, double *x) {
    const Ball *b = (const Ball *)ctx->state;
    x[0] = b->h, x[1] = b->v;
    return 0;
}

int scmil_model_set_states(ScmilContext *ctx, const double *x) {
    Ball *b = (Ball *)ctx->state;
    b->h = x[0], b->v = x[1];
    return 0;
}

int scmil_model_derivatives(ScmilContext *ctx, double t, double *dx) {
    (void)t;
    dx[0] = ((const Ball *)ctx->state)->v;
    dx[1] = -ctx->v[VR_g];
    return 0;
}

int scmil_model_event_indicators(ScmilContext *ctx, double t, double *z) {
    (void)t;
    z[0] = ((const Ball *)ctx->state)->h;
    return 0;
}

int scmil_model_event_update(ScmilContext *ctx, double t, ScmilEvent *ev) {
    Ball *b = (Ball *)ctx->state;
    if (!b->kicked && t >= ctx->v[VR_t_kick]) {
        b->v += ctx->v[VR_dv_kick];
        b->kicked = 1;
        ev->states_changed = 1;
    }
    if (b->h <= 0.0 && b->v < 0.0) {
        b->h = DBL_MIN;
        b->v = -ctx->v[VR_e] * b->v;
        b->bounces++;
        ev->states_changed = 1;
    }
    ev->next_time_defined = !b->kicked;
    ev->next_time = ctx->v[VR_t_kick];
    return 0;
}
