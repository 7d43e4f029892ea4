/* The multistep predictive SD law's loop (P1) in C: the simulation's closed loops around
 * the solver of predictive_solver.c, and the solver's pieces exported for the bound, the
 * NMPC peer and the tests (sdtrack/engine/c_predictive.py).
 *
 * sdtrack_predictive runs loops [0, n_loops) of a batch one after the other; the caller
 * passes each thread its own slice. Work arrays are allocated per loop (host code). */
#include <stdlib.h>
#include <string.h>

#include "loop.h"
#include "predictive_solver.c"

/* How many doubles and int64s qp_layout lays out for n = 2H inputs. */
static int64_t qp_doubles(int64_t n)
{
    return SD_QP_DOUBLES(n);
}

static int64_t qp_ints(int64_t n)
{
    return SD_QP_INTS(n);
}

/* One subproblem on the caller's arrays, work allocated here: qp_step as the tests call it
 * (tests/test_predictive.py, against the KKT conditions and SLSQP). Returns qp_step's pass count,
 * or 0 when the work arrays cannot be allocated. */
int64_t sdtrack_qp_step(const double *a, const double *g, const double *lo, const double *hi,
                        const double *slack, double period, double *d, int64_t n,
                        int64_t max_changes)
{
    double *mem = malloc(sizeof(double) * (size_t)qp_doubles(n));
    int64_t *imem = malloc(sizeof(int64_t) * (size_t)qp_ints(n));
    work wk;
    int64_t passes;
    if (mem == NULL || imem == NULL) {
        free(mem);
        free(imem);
        return 0;
    }
    memset(&wk, 0, sizeof wk);
    qp_layout(&wk, mem, imem, n);
    passes = qp_step(a, g, lo, hi, slack, period, d, n, max_changes, &wk);
    free(mem);
    free(imem);
    return passes;
}

/* The series coefficients of shape_functions, as sdtrack_predictive takes them. */
static series series_of(const double *coefficients)
{
    series c;
    c.sinc = coefficients;
    c.g = coefficients + N_SERIES;
    c.h = coefficients + 2 * N_SERIES;
    return c;
}

/* The problem of one loop: its reference preview (complex positions and velocities), the
 * period, the terminal weight, M points per period over H periods, the series. */
static problem problem_of(const double *zref, const double *zvel, double period,
                          double terminal, int64_t n_pts, int64_t horizon, const series *c)
{
    problem pb;
    pb.zref = (const cplx *)zref;
    pb.zvel = (const cplx *)zvel;
    pb.period = period;
    pb.terminal = terminal;
    pb.n_pts = n_pts;
    pb.horizon = horizon;
    pb.c = c;
    return pb;
}

/* The exact ZOH step of the unicycle (25) over tau from x with inputs (a, w), into out: the
 * estimator (29) with R_q exact (sdtrack.engine.c_predictive.zoh_state). */
void sdtrack_zoh_state(const double *coefficients, const double x[4], double a, double w,
                       double tau, double out[4])
{
    const series c = series_of(coefficients);
    zoh_state(&c, x, a, w, tau, out);
}

/* The residuals of (P1) and, if want_jac, their Jacobian (rows of 2 H columns) over a
 * horizon from x (sdtrack.engine.c_predictive.residuals). Returns the cost |r|^2 / 2, or
 * NAN when the work array cannot be allocated. */
double sdtrack_residuals(const double *coefficients, const double x[4], const double *u,
                         const double *zref, const double *zvel, int64_t k0, double period,
                         int64_t n_pts, int64_t horizon, double terminal, double *r,
                         double *jac, int64_t want_jac)
{
    const series c = series_of(coefficients);
    cplx *dp = malloc(sizeof(cplx) * (size_t)(2 * horizon));
    const problem pb = problem_of(zref, zvel, period, terminal, n_pts, horizon, &c);
    double cost;
    if (dp == NULL)
        return NAN;
    cost = residuals(&pb, x, u, k0, r, jac, dp, (int)want_jac);
    free(dp);
    return cost;
}

/* iterations Gauss-Newton steps of the law on the plan u (2 H, in place; feasible on
 * return) from the estimate x at the reference point k0, work allocated here
 * (sdtrack.engine.c_predictive.gauss_newton). Returns how many subproblems stopped at the
 * pass limit, or -1 when the work arrays cannot be allocated. */
int64_t sdtrack_gauss_newton(const double *coefficients, const double x[4], double *u,
                             const double *zref, const double *zvel, int64_t k0,
                             double period, int64_t n_pts, int64_t horizon,
                             int64_t iterations, double damping, double weight,
                             double terminal, double lim1, double lim2, double v_min,
                             int64_t qp_passes, double max_dv, double max_dth)
{
    const series c = series_of(coefficients);
    const int64_t n = 2 * horizon;
    double *mem = malloc(sizeof(double) * (size_t)SD_WORK_DOUBLES(horizon, n_pts));
    int64_t *imem = malloc(sizeof(int64_t) * (size_t)qp_ints(n));
    cplx *dp = malloc(sizeof(cplx) * (size_t)n);
    const problem pb = problem_of(zref, zvel, period, terminal, n_pts, horizon, &c);
    work wk;
    int64_t capped = -1;
    if (mem != NULL && imem != NULL && dp != NULL) {
        work_layout(&wk, mem, imem, dp, horizon, n_pts);
        capped = gauss_newton(&pb, x, u, k0, iterations, damping, weight, lim1, lim2, v_min,
                              &wk, qp_passes, max_dv, max_dth);
    }
    free(mem);
    free(imem);
    free(dp);
    return capped;
}

/* The SD law's input (29)-(31) at the estimate x (sdtrack.engine.c_predictive.sd_input):
 * out = (a, w). */
void sdtrack_sd_input(const double x[4], const double z[2], const double dz[2],
                      const double dz1[2], double phi21, double phi22, double period,
                      double out[2])
{
    sd_input(x, z, dz, dz1, phi21, phi22, period, &out[0], &out[1]);
}

/* The timing table's columns (sdtrack.timing.COLUMNS, engine/c/loop.h; engine/c_lanes.py
 * checks the order): TM[k * TM_COLS + c]. */
#define TM_COLS N_TM

/* One closed loop: the law's state
 * machine (plan_start, plan_step: its memory y_prev and out, its plan in wk.u) in the
 * nominal loop or, with timed, in the loop that follows the timing table TM and writes the
 * states at the sample instants into XS (timed == 2: on a lost sample the law remembers its
 * estimate, lost_samples = "predict"). Returns -1 if the work arrays cannot be
 * allocated. */
static int run_loop(const problem *pb, const plan_options *o, double *X, double *U,
                    double *XS, const double *TM, int64_t timed, int64_t n_steps,
                    const double *ref0, const double *W, int64_t noisy, int64_t *capped)
{
    const int64_t n = 2 * pb->horizon;
    double *mem = malloc(sizeof(double) * (size_t)SD_WORK_DOUBLES(pb->horizon, pb->n_pts));
    int64_t *imem = malloc(sizeof(int64_t) * (size_t)qp_ints(n));
    cplx *dp = malloc(sizeof(cplx) * (size_t)n);
    work wk;
    double x[4], y[4], y_prev[4], out[2], xa[4], xb[4];
    double q1, q2, a1, a2, b1, b2, d1, tf;
    int64_t k, j, g, m, most, glo, g0;
    int fresh;
    if (mem == NULL || imem == NULL || dp == NULL) {
        free(mem);
        free(imem);
        free(dp);
        return -1;
    }
    work_layout(&wk, mem, imem, dp, pb->horizon, pb->n_pts);
    for (j = 0; j < 4; j++) x[j] = X[j];
    for (j = 0; j < 4; j++) y[j] = noisy ? x[j] + W[j] : x[j];
    *capped = plan_start(pb, &wk, o, y, ref0, y_prev, out);
    if (!timed) {
        for (k = 0; k < n_steps; k++) {
            if (k > 0) {
                for (j = 0; j < 4; j++) y[j] = noisy ? x[j] + W[k * 4 + j] : x[j];
                *capped += plan_step(pb, &wk, o, y, 0, k * pb->n_pts, y_prev, out);
            }
            U[k * 2] = out[0];
            U[k * 2 + 1] = out[1];
            zoh_state(pb->c, x, out[0], out[1], pb->period, x);
            for (j = 0; j < 4; j++) X[(k + 1) * 4 + j] = x[j];
        }
    } else {
        q1 = out[0]; /* the pending output */
        q2 = out[1];
        a1 = out[0]; /* the applied input: U_0 until the first actuation */
        a2 = out[1];
        most = (int64_t)TM[TM_GRID];
        glo = 1;
        for (k = 0; k < n_steps; k++) {
            const double *tk = TM + k * TM_COLS;
            if (k > 0) {
                if (tk[TM_PRE] > 0.5) {
                    a1 = q1;
                    a2 = q2;
                }
                fresh = tk[TM_FRESH] > 0.5;
                if (fresh)
                    for (j = 0; j < 4; j++) y[j] = noisy ? x[j] + W[k * 4 + j] : x[j];
                if (tk[TM_RUN] > 0.5) {
                    *capped += plan_step(pb, &wk, o, y, !fresh && timed == 2, k * pb->n_pts,
                                         y_prev, out);
                    q1 = out[0];
                    q2 = out[1];
                }
            }
            for (j = 0; j < 4; j++) XS[k * 4 + j] = x[j];
            d1 = tk[TM_D1];
            for (j = 0; j < 4; j++) xa[j] = x[j];
            b1 = a1;
            b2 = a2;
            zoh_state(pb->c, x, a1, a2, d1, x);
            for (j = 0; j < 4; j++) xb[j] = x[j];
            if (tk[TM_APPLY] > 0.5) {
                a1 = q1;
                a2 = q2;
            }
            zoh_state(pb->c, x, a1, a2, tk[TM_D2], x);
            g0 = glo;
            for (m = 0; m < most; m++) {
                g = g0 + m;
                if (g <= n_steps
                    && (double)(g - k - 1) * pb->period - TM[(k + 1) * TM_COLS + TM_OFFSET] < 0.0) {
                    const double tau = (double)(g - k) * pb->period - tk[TM_OFFSET];
                    if (tau >= d1)
                        zoh_state(pb->c, xb, a1, a2, tau - d1, X + g * 4);
                    else
                        zoh_state(pb->c, xa, b1, b2, tau, X + g * 4);
                    glo++;
                }
            }
            U[k * 2] = a1;
            U[k * 2 + 1] = a2;
        }
        for (j = 0; j < 4; j++) XS[n_steps * 4 + j] = x[j];
        tf = 0.0; /* after the last sample: held from it, instant to instant */
        for (g = glo; g <= n_steps; g++) {
            const double tau = (double)(g - n_steps) * pb->period
                               - TM[n_steps * TM_COLS + TM_OFFSET];
            zoh_state(pb->c, x, a1, a2, tau - tf, x);
            for (j = 0; j < 4; j++) X[g * 4 + j] = x[j];
            tf = tau;
        }
    }
    free(mem);
    free(imem);
    free(dp);
    return 0;
}

/* Every loop of a batch (plan[b] = (L1, L2, V_min, phi21, phi22), sat[b] the actuator
 * saturation; one row shared when the array has one). zref (R, zlen) and zvel (R, zvlen)
 * are complex128, ref0 (R, 3, 2). capped[b]: how many of loop b's subproblems stopped at
 * the pass limit qp_passes (0: the default). With timed, tm (n_tm, N + 1, TM_COLS) holds
 * the loops' timing tables (one shared when n_tm is 1) and xs (B, N + 1, 4) receives the
 * states at the sample instants. Returns the number of loops that could not run. */
int64_t sdtrack_predictive(int64_t n_loops, int64_t n_steps, double *states, double *inputs,
                           const double *zref, int64_t n_zref, int64_t zlen, const double *zvel,
                           int64_t zvlen, const double *ref0, const double *noise,
                           int64_t n_noise, int64_t noisy, double period, int64_t n_pts,
                           int64_t horizon, int64_t iterations, int64_t first_iterations,
                           double damping, double weight, double terminal, const double *plan,
                           int64_t n_plan, const double *sat, int64_t n_sat,
                           const double *coefficients, double max_dv, double max_dth,
                           int64_t qp_passes, int64_t *capped, const double *tm,
                           int64_t n_tm, double *xs, int64_t timed)
{
    const series c = series_of(coefficients);
    int64_t b, failed = 0;
    for (b = 0; b < n_loops; b++) {
        const int64_t rb = b < n_zref - 1 ? b : n_zref - 1;
        const double *pl = plan + (b < n_plan - 1 ? b : n_plan - 1) * 5;
        const double *sb = sat + (b < n_sat - 1 ? b : n_sat - 1) * 2;
        const double *w = noise + (b < n_noise - 1 ? b : n_noise - 1) * (n_steps + 1) * 4;
        const double *tb = tm + (b < n_tm - 1 ? b : n_tm - 1) * (timed ? (n_steps + 1) : 1)
                                    * TM_COLS;
        double *xsb = xs + (timed ? b * (n_steps + 1) * 4 : 0);
        problem pb;
        plan_options o;
        o.damping = damping;
        o.weight = weight;
        o.lim1 = pl[0];
        o.lim2 = pl[1];
        o.v_min = pl[2];
        o.sat1 = sb[0];
        o.sat2 = sb[1];
        o.phi21 = pl[3];
        o.phi22 = pl[4];
        o.max_dv = max_dv;
        o.max_dth = max_dth;
        o.iterations = iterations;
        o.first_iterations = first_iterations;
        o.qp_passes = qp_passes;
        pb = problem_of(zref + 2 * rb * zlen, zvel + 2 * rb * zvlen, period, terminal, n_pts,
                        horizon, &c);
        if (run_loop(&pb, &o, states + b * (n_steps + 1) * 4, inputs + b * n_steps * 2, xsb,
                     tb, timed, n_steps, ref0 + rb * 6, w, noisy, capped + b) != 0)
            failed++;
    }
    return failed;
}
