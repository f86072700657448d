/*
 * me_rhs.c -- the communication step of the harness's Model Exchange unit
 * (harness/fmi/me_unit.py), in C.
 *
 * A Model Exchange FMU is integrated by the importer: per right-hand-side evaluation it sets
 * time and states and reads the derivatives. From Python that costs ~10 us per evaluation, so
 * the whole step is made here, through the FMU's own function pointers:
 *  - scmil_me_rhs / scmil_me_roots: CVode's right-hand-side and root functions (CVode, from
 *    FMPy's bundled SUNDIALS, calls them directly);
 *  - scmil_me_fixed: explicit Euler / classical RK4 sub-steps, stopping at the first sub-step
 *    in which an event indicator changed sign or the FMU asked for a step event;
 *  - scmil_me_do_step: one communication step with time, state and step events (event mode,
 *    discrete-state iteration, continuous-time mode, integrator restart);
 *  - scmil_me_set_real / _get_real / _do_step have the FMI 2.0 co-simulation signatures with
 *    the MeFmu as the component, so the master's fast-path kernel can drive the unit too.
 * The FMI 2.0 and 3.0 signatures of SetTime / SetContinuousStates / GetDerivatives /
 * GetEventIndicators / EnterEventMode / EnterContinuousTimeMode / GetContinuousStates are the
 * same in C; Get/SetReal(Float64), CompletedIntegratorStep and the discrete-state update differ.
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
typedef int (*EnterMode)(void *);
typedef struct {
    int newDiscreteStatesNeeded, terminateSimulation, nominalsOfContinuousStatesChanged,
        valuesOfContinuousStatesChanged, nextEventTimeDefined;
    double nextEventTime;
} Fmi2EventInfo;
typedef int (*NewDiscrete2)(void *, Fmi2EventInfo *);
typedef int (*UpdateDiscrete3)(void *, bool *, bool *, bool *, bool *, bool *, double *);
typedef int (*Real2)(void *, const unsigned *, size_t, double *);
typedef int (*Real3)(void *, const unsigned *, size_t, double *, size_t);

#define LOG_SIZE 64
enum { WHY_NONE = 0, WHY_TIME = 1, WHY_STATE = 2, WHY_STEP = 3 };
enum { R_NONE = 0, R_FMI = 1, R_TERMINATE = 2, R_STUCK = 3, R_CVODE = 4 };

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
    /* the rest of the FMU's functions the step needs */
    void *set_real, *get_real, *enter_event, *discrete, *enter_ct, *get_x;
    int solver;           /* 0 CVode, 1 explicit Euler, 4 RK4 */
    double internal_step; /* fixed-step methods: largest sub-step (0: one per segment) */
    double *x, *z_prev, *z, *work, *x0, *z0; /* nx, nz, nz, 5 nx, nx, nz */
    double *last_in;      /* the last Real inputs set (n_in), to see when they change */
    int n_in;
    int reinit;           /* restart CVode before the next segment: 1 cold, 2 warm */
    int next_defined;
    double next_time;     /* the next time event */
    long n_events[3];     /* time, state, step events handled */
    long restarts;
    int reason, cv_flag;  /* why the last failing call failed (R_*), CVode's flag */
    double time;
    double log_t[LOG_SIZE]; /* the first LOG_SIZE events: time and kind (0 initial, WHY_*) */
    int log_kind[LOG_SIZE];
    long n_log;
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
    double *dx = m->data(ydot);
    if (m->nx == 0) dx[0] = 0.0; /* no states: CVode integrates one dummy state (root finding) */
    return eval(m, t, m->data(y), dx);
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
    m->reinit = 0;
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

/* ---- one communication step with events ---- */

static int fmi_fail(MeFmu *m, int st, int call, double t) {
    if (failed(m, st, call, t)) {
        m->reason = R_FMI;
        return 1;
    }
    return 0;
}

/* Event mode at t (enter = 0: the FMU is in event mode already, after initialization): the
 * discrete-state iteration, continuous-time mode, states re-read, integrator restarted. */
int scmil_me_event(MeFmu *m, double t, int kind, int enter) {
    if (m->n_log < LOG_SIZE) {
        m->log_t[m->n_log] = t;
        m->log_kind[m->n_log] = kind;
    }
    m->n_log++;
    if (kind > 0) m->n_events[kind - 1]++;
    if (enter && fmi_fail(m, ((EnterMode)m->enter_event)(m->comp), 6, t)) return 3;
    int changed = 0, again = 1, iterations = 0;
    while (again) {
        int terminate, next_defined;
        double next_time;
        if (m->fmi3) {
            bool need, term, nominals, values, defined;
            double nt = 0.0;
            if (fmi_fail(m, ((UpdateDiscrete3)m->discrete)(m->comp, &need, &term, &nominals, &values,
                                                         &defined, &nt), 7, t))
                return 3;
            again = need, terminate = term, changed |= values, next_defined = defined, next_time = nt;
        } else {
            Fmi2EventInfo info = {0, 0, 0, 0, 0, 0.0};
            if (fmi_fail(m, ((NewDiscrete2)m->discrete)(m->comp, &info), 7, t)) return 3;
            again = info.newDiscreteStatesNeeded, terminate = info.terminateSimulation;
            changed |= info.valuesOfContinuousStatesChanged;
            next_defined = info.nextEventTimeDefined, next_time = info.nextEventTime;
        }
        if (terminate) {
            m->reason = R_TERMINATE;
            m->t_fail = t;
            return 3;
        }
        if (++iterations > 100) {
            m->reason = R_STUCK;
            m->t_fail = t;
            return 3;
        }
        m->next_defined = next_defined;
        m->next_time = next_time;
    }
    if (fmi_fail(m, ((EnterMode)m->enter_ct)(m->comp), 8, t)) return 3;
    if ((changed || !enter) && fmi_fail(m, ((GetX)m->get_x)(m->comp, m->x, (size_t)m->nx), 9, t))
        return 3;
    if (fmi_fail(m, m->set_time(m->comp, t), 1, t)) return 3;
    if (fmi_fail(m, m->set_x(m->comp, m->x, (size_t)m->nx), 2, t)) return 3;
    if (m->nz > 0 && fmi_fail(m, m->get_z(m->comp, m->z_prev, (size_t)m->nz), 4, t)) return 3;
    m->reinit = 1;
    m->restarts++;
    m->time = t;
    return 0;
}

/* Integrate from t to t_stop (span = t_stop - t, given exactly by the caller), or to the
 * first state / step event; *why = WHY_*. Returns 0, or 3 on an error (reason set). */
static int advance(MeFmu *m, double t, double t_stop, double span, double *t_out, int *why) {
    *why = WHY_NONE;
    if (m->solver == 0) {
        int f = scmil_me_cvode(m, t, t_stop, m->reinit, m->x, t_out);
        if (f < 0) {
            if (f != -1000) m->reason = R_CVODE, m->cv_flag = f, m->t_fail = t;
            else m->reason = R_FMI;
            return 3;
        }
        if (f == 2) {
            *why = WHY_STATE;
            return 0;
        }
        int c = completed(m, *t_out);
        if (c < 0) return m->reason = R_FMI, 3;
        if (c == 2) return m->reason = R_TERMINATE, m->t_fail = *t_out, 3;
        if (c == 1) *why = WHY_STEP;
        return 0;
    }
    const double hmax = m->internal_step > 0.0 ? m->internal_step : span;
    long n = (long)ceil(span / hmax - 1e-9);
    if (n < 1) n = 1;
    const double dt = span / (double)n;
    int w;
    long k = scmil_me_fixed(m, m->solver, t, dt, n, m->x, m->work, m->z_prev, m->z, &w);
    if (k < 0) return m->reason = R_FMI, 3;
    if (w == 0) {
        *t_out = t_stop;
        return 0;
    }
    if (w == 3) return m->reason = R_TERMINATE, m->t_fail = t + (double)k * dt, 3;
    if (w == 2) {
        *t_out = t + (double)k * dt;
        *why = WHY_STEP;
        return 0;
    }
    /* an indicator changed sign in sub-step k: bisect it; the segment ends just after */
    const double t0 = t + (double)k * dt;
    double lo = 0.0, hi = dt;
    for (int j = 0; j < m->nx; j++) m->x0[j] = m->x[j];
    for (int j = 0; j < m->nz; j++) m->z0[j] = m->z_prev[j];
    while (hi - lo > 1e-10) {
        const double mid = 0.5 * (lo + hi);
        for (int j = 0; j < m->nx; j++) m->x[j] = m->x0[j];
        for (int j = 0; j < m->nz; j++) m->z_prev[j] = m->z0[j];
        if (scmil_me_fixed(m, m->solver, t0, mid, 1, m->x, m->work, m->z_prev, m->z, &w) < 0)
            return m->reason = R_FMI, 3;
        if (w == 1) hi = mid;
        else lo = mid;
    }
    for (int j = 0; j < m->nx; j++) m->x[j] = m->x0[j];
    const int nz = m->nz;
    m->nz = 0; /* the sub-step across the crossing, indicators not checked */
    long r = scmil_me_fixed(m, m->solver, t0, hi, 1, m->x, m->work, m->z_prev, m->z, &w);
    m->nz = nz;
    if (r < 0) return m->reason = R_FMI, 3;
    *t_out = t0 + hi;
    *why = WHY_STATE;
    return 0;
}

/* fmi2DoStep's signature with the MeFmu as component: one communication step, inputs held. */
int scmil_me_do_step(MeFmu *m, double t, double h, int no_set_prior) {
    (void)no_set_prior;
    m->reason = R_NONE;
    m->status = 0;
    const double t_end = t + h, eps = 1e-12 * (1.0 + fabs(t_end));
    double time = t;
    int first = 1;
    long segments = 0;
    while (time < t_end - eps) {
        if (++segments > 100000) { /* events that do not let time advance */
            m->reason = R_STUCK;
            m->t_fail = time;
            return 3;
        }
        const double t_stop = (m->next_defined && m->next_time < t_end - eps) ? m->next_time : t_end;
        const double span = (first && t_stop == t_end) ? h : t_stop - time;
        first = 0;
        double reached = time;
        int why = WHY_NONE;
        /* a time event at the current time (e.g. right after initialization): no integration */
        if (t_stop - time > eps && advance(m, time, t_stop, span, &reached, &why)) return 3;
        time = reached;
        if (m->next_defined && time >= m->next_time - eps) why = WHY_TIME;
        if (why != WHY_NONE && scmil_me_event(m, time, why, 1)) return 3;
    }
    m->time = t_end;
    return 0;
}

/* fmi2SetReal's signature with the MeFmu as component; a change of the inputs is a jump of the
 * right-hand side, after which CVode restarts (warm: with its last step size). */
int scmil_me_set_real(MeFmu *m, const unsigned *vr, size_t n, const double *v) {
    int changed = (int)n != m->n_in;
    for (size_t i = 0; i < n && !changed; i++) changed = v[i] != m->last_in[i];
    if (changed) {
        for (size_t i = 0; i < n && (int)i < m->n_in; i++) m->last_in[i] = v[i];
        if (!m->reinit && m->solver == 0) {
            m->reinit = 2;
            m->restarts++;
        }
    }
    if (m->fmi3) return ((Real3)m->set_real)(m->comp, vr, n, (double *)v, n);
    return ((Real2)m->set_real)(m->comp, vr, n, (double *)v);
}

/* fmi2GetReal's signature with the MeFmu as component. */
int scmil_me_get_real(MeFmu *m, const unsigned *vr, size_t n, double *v) {
    if (m->fmi3) return ((Real3)m->get_real)(m->comp, vr, n, v, n);
    return ((Real2)m->get_real)(m->comp, vr, n, v);
}
