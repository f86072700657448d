/*
 * Test FMU "FaultyCar": the third-party test vehicle (tests/third_party_vehicle/model.c) that
 * misbehaves as its parameter `fault` says, from t >= fault_time on:
 *   0 (default) the plain vehicle;
 *   1 fmi2DoStep dereferences NULL (SIGSEGV);      2 fmi2DoStep never returns (hang);
 *   3 fmi2ExitInitializationMode fails (the model's initialisation returns an error);
 *   4 fmi2DoStep returns fmi2Error;                5 fmi2GetReal fails (the outputs cannot be
 *     computed: the layer's lazy update returns an error);
 *   6 fmi2DoStep calls abort() (SIGABRT).
 */
#define _POSIX_C_SOURCE 200809L
#include <stdlib.h>
#include <time.h>

#define scmil_model_do_step tp_do_step
#define scmil_model_initialize tp_initialize
#define scmil_model_update_outputs tp_update_outputs
#include "model.c"
#undef scmil_model_do_step
#undef scmil_model_initialize
#undef scmil_model_update_outputs

int scmil_model_initialize(ScmilContext *ctx, double t0) {
    ctx->v[VR_fault_clock] = t0;
    if (ctx->v[VR_fault] == 3.0) {
        scmil_log_error(ctx, "FaultyCar: planted initialisation failure (fault = 3)");
        return 1;
    }
    return tp_initialize(ctx, t0);
}

int scmil_model_update_outputs(ScmilContext *ctx) {
    const double *p = ctx->v;
    if (p[VR_fault] == 5.0 && p[VR_fault_clock] >= p[VR_fault_time]) {
        scmil_log_error(ctx, "FaultyCar: planted output failure (fault = 5)");
        return 1;
    }
    return tp_update_outputs(ctx);
}

int scmil_model_do_step(ScmilContext *ctx, double t, double h) {
    const double *p = ctx->v;
    int due = t >= p[VR_fault_time];
    if (due && p[VR_fault] == 1.0) {
        volatile int *nowhere = 0;
        *nowhere = 1; /* segmentation fault */
    }
    if (due && p[VR_fault] == 2.0) {
        const struct timespec second = {1, 0};
        for (;;) nanosleep(&second, 0); /* hang */
    }
    if (due && p[VR_fault] == 4.0) {
        scmil_log_error(ctx, "FaultyCar: planted step failure (fault = 4) at t = %g s", t);
        return 1;
    }
    if (due && p[VR_fault] == 6.0) abort();
    ctx->v[VR_fault_clock] = t + h;
    return tp_do_step(ctx, t, h);
}
