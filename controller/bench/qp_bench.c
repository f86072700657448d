/*
 * qp_bench.c -- time the generated qrqp solver directly, outside any FMU or harness.
 *
 * Usage: qp_bench FILE REPEATS. FILE holds doubles: n, nnz_a, n_qp, the nonzeros of A, then per
 * QP h (n*n, column-major), g, lba, uba, lbx, ubx, x0 (n each). Each QP is solved REPEATS times
 * from the same start; prints per QP: min and median wall time (s), iterations, return code.
 * Built and run by harness/bench_mpc.py.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "scmil_ctrl_gen.h"

extern
#if defined(__GNUC__) || defined(__clang__)
__thread
#endif
long long scmil_ctrl_qp_iterations;

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int cmp(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    FILE *f;
    double hdr[3], *a_nz, *qp, *times, x[1024], lam_a[1024], lam_x[1024], cost;
    long n, nnz, nqp, rep, per, q, r;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    const casadi_real **arg;
    casadi_real **res, *w;
    casadi_int *iw;
    if (argc != 3) { fprintf(stderr, "usage: qp_bench FILE REPEATS\n"); return 2; }
    f = fopen(argv[1], "rb");
    if (!f || fread(hdr, sizeof(double), 3, f) != 3) { fprintf(stderr, "cannot read %s\n", argv[1]); return 2; }
    n = (long)hdr[0]; nnz = (long)hdr[1]; nqp = (long)hdr[2]; rep = atol(argv[2]);
    if (n > 1024 || rep < 1) { fprintf(stderr, "bad sizes\n"); return 2; }
    per = n * n + 6 * n;
    a_nz = malloc(sizeof(double) * nnz);
    qp = malloc(sizeof(double) * per * nqp);
    times = malloc(sizeof(double) * rep);
    if (fread(a_nz, sizeof(double), nnz, f) != (size_t)nnz
        || fread(qp, sizeof(double), per * nqp, f) != (size_t)(per * nqp)) {
        fprintf(stderr, "short file %s\n", argv[1]);
        return 2;
    }
    fclose(f);
    scmil_ctrl_qp_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    arg = malloc(sizeof(*arg) * (sz_arg > 12 ? sz_arg : 12));
    res = malloc(sizeof(*res) * (sz_res > 4 ? sz_res : 4));
    iw = malloc(sizeof(*iw) * (sz_iw > 0 ? sz_iw : 1));
    w = malloc(sizeof(*w) * (sz_w > 0 ? sz_w : 1));
    for (q = 0; q < nqp; ++q) {
        const double *d = qp + q * per;
        int rc = 0;
        for (r = 0; r < rep; ++r) {
            double t0, t1;
            arg[0] = d; arg[1] = d + n * n; arg[2] = a_nz; arg[3] = d + n * n + n;
            arg[4] = d + n * n + 2 * n; arg[5] = d + n * n + 3 * n; arg[6] = d + n * n + 4 * n;
            arg[7] = d + n * n + 5 * n; arg[8] = 0; arg[9] = 0; arg[10] = 0; arg[11] = 0;
            res[0] = x; res[1] = &cost; res[2] = lam_a; res[3] = lam_x;
            t0 = now_s();
            rc = scmil_ctrl_qp(arg, res, iw, w, 0);
            t1 = now_s();
            times[r] = t1 - t0;
        }
        qsort(times, rep, sizeof(double), cmp);
        printf("%.9e %.9e %lld %d\n", times[0], times[rep / 2], scmil_ctrl_qp_iterations, rc);
    }
    return 0;
}
