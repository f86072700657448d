/*
 * Test FMU "SaeCar": the third-party test vehicle (tests/third_party_vehicle/model.c, ISO 8855
 * inside) seen through an SAE J670 interface in degrees: y to the right, yaw clockwise positive,
 * steer angle in deg positive to the right, heading in deg, yaw rate in deg/s; lateral speed,
 * acceleration and front force positive to the right. Initial pose parameters in the same
 * convention (y_init right, yaw_init deg clockwise). Its port map must flip and scale.
 */
#include <math.h>

#define scmil_model_initialize tp_initialize
#define scmil_model_update_outputs tp_update_outputs
#define scmil_model_do_step tp_do_step
#include "model.c"
#undef scmil_model_initialize
#undef scmil_model_update_outputs
#undef scmil_model_do_step

#define DEG (3.14159265358979323846 / 180.0)

/* Run `call` with the SAE inputs/parameters converted to ISO, then convert the outputs. */
#define ISO_CALL(ctx, call)                                                                    \
    do {                                                                                       \
        double *p_ = (ctx)->v;                                                                 \
        const double steer = p_[VR_steer_angle], yi = p_[VR_y_init], yawi = p_[VR_yaw_init];  \
        p_[VR_steer_angle] = -steer * DEG;                                                     \
        p_[VR_y_init] = -yi;                                                                   \
        p_[VR_yaw_init] = -yawi * DEG;                                                         \
        const int rc_ = (call);                                                                \
        p_[VR_steer_angle] = steer;                                                            \
        p_[VR_y_init] = yi;                                                                    \
        p_[VR_yaw_init] = yawi;                                                                \
        to_sae(p_);                                                                            \
        return rc_;                                                                            \
    } while (0)

static void to_sae(double *p) {
    p[VR_pos_y] = -p[VR_pos_y];
    p[VR_heading] = -p[VR_heading] / DEG;
    p[VR_yaw_rate] = -p[VR_yaw_rate] / DEG;
    p[VR_lat_speed] = -p[VR_lat_speed];
    p[VR_lat_acc] = -p[VR_lat_acc];
    p[VR_front_force] = -p[VR_front_force];
}

int scmil_model_initialize(ScmilContext *ctx, double t0) { ISO_CALL(ctx, tp_initialize(ctx, t0)); }

int scmil_model_update_outputs(ScmilContext *ctx) { ISO_CALL(ctx, tp_update_outputs(ctx)); }

int scmil_model_do_step(ScmilContext *ctx, double t, double h) {
    ISO_CALL(ctx, tp_do_step(ctx, t, h));
}
