/*
 * Test FMU "FaultyCar": the third-party test vehicle (tests/third_party_vehicle/model.c) whose
 * fmi2DoStep misbehaves from t >= fault_time: fault = 1 dereferences NULL (SIGSEGV), fault = 2
 * never returns (sleeps forever), fault = 0 (default) is the plain vehicle.
 */
#define _POSIX_C_SOURCE 200809L
#include <time.h>

#define scmil_model_do_step tp_do_step
#include "model.c"
#undef scmil_model_do_step

int scmil_model_do_step(ScmilContext *ctx, double t, double h) {
    const double *p = ctx->v;
    if (t >= p[VR_fault_time] && p[VR_fault] == 1.0) {
        volatile int *nowhere = 0;
        *nowhere = 1; /* segmentation fault */
    }
    if (t >= p[VR_fault_time] && p[VR_fault] == 2.0) {
        const struct timespec second = {1, 0};
        for (;;) nanosleep(&second, 0); /* hang */
    }
    return tp_do_step(ctx, t, h);
}
