/*
 * me_rhs.c -- the inner loops of the harness's Model Exchange unit (harness/fmi/me_unit.py).
 *
 * A Model Exchange FMU is integrated by the importer: per right-hand-side evaluation it sets
 * time and states and reads the derivatives. Doing that from Python costs ~10 us per
 * evaluation, so the evaluations are made here, through the FMU's own function pointers:
 *  - scmil_me_rhs / scmil_me_roots: CVode's right-hand-side and root functions (CVode, from
 *    FMPy's bundled SUNDIALS, calls them directly);
 *  - scmil_me_fixed: explicit Euler / classical RK4 sub-steps, reporting the first sub-step in
 *    which an event indicator changed sign or the FMU asked for a step event.
 * The FMI 2.0 and 3.0 signatures of SetTime / SetContinuousStates / GetDerivatives /
 * GetEventIndicators are the same in C; CompletedIntegratorStep differs in its Boolean type.
 */
#include <math.h>
#include <stdbool.h>
#include <stddef.h>

typedef int (*SetTime)(void *, double);
typedef int (*SetX)(void *, const double *, size_t);
typedef int (*GetX)(void *, double *, size_t);
typedef double *(*GetData)(void *);
typedef int (*Completed2)(void *, int, int *, int *);
typedef int (*Completed3)(void *, bool, bool *, bool *);
typedef int (*CvReInit)(void *, double, void *);
typedef int (*CvSetStop)(void *, double);
typedef int (*CvStep)(void *, double, void *, double *, int);
typedef int (*CvGetLast)(void *, double *);

typedef struct {
    void *comp;
    SetTime set_time;
    SetX set_x;
    GetX get_dx;
    GetX get_z;
    void *completed; /* NULL: the FMU does not need completedIntegratorStep */
    GetData data;    /* N_VGetArrayPointer of the SUNDIALS serial vector */
    int nx, nz, fmi3;
    int status;      /* first FMI status > Warning, with the call that returned it */
    int failed_call; /* 1 SetTime, 2 SetContinuousStates, 3 GetDerivatives, 4 GetEventIndicators,
                        5 CompletedIntegratorStep */
    double t_fail;
    long n_rhs;      /* right-hand-side evaluations (statistics) */
    /* CVode (from FMPy's SUNDIALS): memory, state vector, CVodeReInit, CVodeSetStopTime, CVode */
    void *cv_mem, *cv_y;
    CvReInit cv_reinit;
    CvSetStop cv_set_stop;
    CvStep cv_step;
    CvGetLast cv_get_last; /* CVodeGetLastStep */
    CvSetStop cv_set_init; /* CVodeSetInitStep */
} MeFmu;

static int failed(MeFmu *m, int st, int call, double t) {
    if (st > 1 && m->status <= 1) {
        m->status = st;
        m->failed_call = call;
        m->t_fail = t;
    }
    return st > 1;
}

static int eval(MeFmu *m, double t, const double *x, double *dx) {
    m->n_rhs++;
    if (failed(m, m->set_time(m->comp, t), 1, t)) return -1;
    if (failed(m, m->set_x(m->comp, x, (size_t)m->nx), 2, t)) return -1;
    if (failed(m, m->get_dx(m->comp, dx, (size_t)m->nx), 3, t)) return -1;
    return 0;
}

static int indicators(MeFmu *m, double t, const double *x, double *z) {
    if (failed(m, m->set_time(m->comp, t), 1, t)) return -1;
    if (failed(m, m->set_x(m->comp, x, (size_t)m->nx), 2, t)) return -1;
    if (failed(m, m->get_z(m->comp, z, (size_t)m->nz), 4, t)) return -1;
    return 0;
}

/* CVRhsFn: a negative return is unrecoverable (CVode stops with CV_RHSFUNC_FAIL). */
int scmil_me_rhs(double t, void *y, void *ydot, void *user_data) {
    MeFmu *m = (MeFmu *)user_data;
    return eval(m, t, m->data(y), m->data(ydot));
}

/* CVRootFn */
int scmil_me_roots(double t, void *y, double *g, void *user_data) {
    MeFmu *m = (MeFmu *)user_data;
    return indicators(m, t, m->data(y), g);
}

/* Step event request after a completed integrator step (1 = enter event mode, 2 = terminate). */
static int completed(MeFmu *m, double t) {
    if (!m->completed) return 0;
    int st;
    int enter = 0, term = 0;
    if (m->fmi3) {
        bool e = false, tr = false;
        st = ((Completed3)m->completed)(m->comp, true, &e, &tr);
        enter = e, term = tr;
    } else {
        st = ((Completed2)m->completed)(m->comp, 1, &enter, &term);
    }
    if (failed(m, st, 5, t)) return -1;
    return term ? 2 : enter ? 1 : 0;
}

/*
 * n sub-steps of size dt from (t, x) with method 1 (explicit Euler) or 4 (classical RK4); x is
 * updated in place, work holds 5 * nx doubles, z_prev (nz) the indicators at the start (updated).
 * Returns the number of sub-steps completed (n when none stopped), and in *why why it stopped
 * early: 0 no, 1 an indicator changed sign in sub-step k (x is the state at its start, z_prev
 * the indicators there), 2 a step event after sub-step k - 1, 3 terminate requested; -1 on an
 * FMI error (see status / failed_call / t_fail). After the call the FMU holds time and states
 * of the returned point.
 */
long scmil_me_fixed(MeFmu *m, int method, double t, double dt, long n, double *x, double *work,
                    double *z_prev, double *z, int *why) {
    const int nx = m->nx;
    double *k1 = work, *k2 = work + nx, *k3 = work + 2 * nx, *k4 = work + 3 * nx, *xs = work + 4 * nx;
    *why = 0;
    for (long i = 0; i < n; i++) {
        const double t0 = t + (double)i * dt, t1 = t + (double)(i + 1) * dt;
        if (eval(m, t0, x, k1)) return -1;
        if (method == 1) {
            for (int j = 0; j < nx; j++) xs[j] = x[j] + dt * k1[j];
        } else {
            for (int j = 0; j < nx; j++) xs[j] = x[j] + 0.5 * dt * k1[j];
            if (eval(m, t0 + 0.5 * dt, xs, k2)) return -1;
            for (int j = 0; j < nx; j++) xs[j] = x[j] + 0.5 * dt * k2[j];
            if (eval(m, t0 + 0.5 * dt, xs, k3)) return -1;
            for (int j = 0; j < nx; j++) xs[j] = x[j] + dt * k3[j];
            if (eval(m, t1, xs, k4)) return -1;
            for (int j = 0; j < nx; j++) xs[j] = x[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
        }
        if (m->nz > 0) {
            if (indicators(m, t1, xs, z)) return -1;
            int crossed = 0;
            for (int j = 0; j < m->nz; j++)
                if ((z_prev[j] > 0.0 && z[j] <= 0.0) || (z_prev[j] <= 0.0 && z[j] > 0.0)) crossed = 1;
            if (crossed) {
                /* leave x at the start of the sub-step; the FMU back there too */
                if (failed(m, m->set_time(m->comp, t0), 1, t0)) return -1;
                if (failed(m, m->set_x(m->comp, x, (size_t)nx), 2, t0)) return -1;
                *why = 1;
                return i;
            }
            for (int j = 0; j < m->nz; j++) z_prev[j] = z[j];
        }
        for (int j = 0; j < nx; j++) x[j] = xs[j];
        if (failed(m, m->set_time(m->comp, t1), 1, t1)) return -1;
        if (failed(m, m->set_x(m->comp, x, (size_t)nx), 2, t1)) return -1;
        int c = completed(m, t1);
        if (c < 0) return -1;
        if (c > 0) {
            *why = c == 1 ? 2 : 3;
            return i + 1;
        }
    }
    return n;
}

/*
 * One CVode segment from t to t_stop (never past it: stop time) or the first root, in one call
 * from Python: restart first when `reinit` (x -> CVode's vector), then integrate and leave the
 * FMU (SetTime, SetContinuousStates) and x at the point reached (*tret). Returns CVode's flag
 * (0 / 1 reached t_stop, 2 root), a negative CVode flag, or -1000 after an FMI error.
 */
int scmil_me_cvode(MeFmu *m, double t, double t_stop, int reinit, double *x, double *tret) {
    double *y = m->data(m->cv_y);
    if (reinit) {
        /* Warm restart: the first step is the last one taken (not larger than the segment), so
         * CVode does not probe its way up from a tiny estimate at every input change. */
        double h_last = 0.0;
        if (reinit == 2 && m->cv_get_last(m->cv_mem, &h_last) < 0) h_last = 0.0;
        for (int j = 0; j < m->nx; j++) y[j] = x[j];
        int f = m->cv_reinit(m->cv_mem, t, m->cv_y);
        if (f < 0) return f;
        if (h_last > 0.0 && m->cv_set_init(m->cv_mem, fmin(h_last, t_stop - t)) < 0) return -1001;
    }
    int f = m->cv_set_stop(m->cv_mem, t_stop);
    if (f < 0) return f;
    f = m->cv_step(m->cv_mem, t_stop, m->cv_y, tret, 1 /* CV_NORMAL */);
    if (f < 0) return m->status > 1 ? -1000 : f;
    for (int j = 0; j < m->nx; j++) x[j] = y[j];
    if (failed(m, m->set_time(m->comp, *tret), 1, *tret)) return -1000;
    if (failed(m, m->set_x(m->comp, x, (size_t)m->nx), 2, *tret)) return -1000;
    return f;
}
