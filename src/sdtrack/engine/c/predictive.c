/* The multistep predictive SD law's loop (P1) in C: the simulation's closed loops around
 * the solver of predictive_solver.c (the twin of sdtrack/engine/predictive_kernel.py,
 * statement for statement: the numba kernel's bits).
 *
 * sdtrack_predictive runs loops [0, n_loops) of a batch one after the other; the caller
 * passes each thread its own slice. Work arrays are allocated per loop (host code). */
#include <stdlib.h>
#include <string.h>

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
 * (tests/test_predictive.py, against the numba kernel's bits). Returns qp_step's pass count,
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

/* The timing table's columns (sdtrack.timing.COLUMNS; engine/c_predictive.py checks the
 * order): TM[k * TM_COLS + c]. */
#define TM_COLS 11
#define TM_FRESH 2
#define TM_OFFSET 3
#define TM_D1 4
#define TM_D2 5
#define TM_RUN 6
#define TM_PRE 7
#define TM_APPLY 8
#define TM_GRID 10

/* One closed loop, the twin of predictive_kernel.run_loop (its docstring): the law's state
 * is the last sample read (y_prev), the last input sent (o1, o2) and the plan (wk.u); with
 * timed, the loop follows the timing table TM and writes the states at the sample instants
 * into XS (timed == 2: on a lost sample the law remembers its estimate, lost_samples =
 * "predict"). Returns -1 if the work arrays cannot be allocated. */
static int run_loop(const problem *pb, double *X, double *U, double *XS, const double *TM,
                    int64_t timed, int64_t n_steps, const double *ref0, const double *W,
                    int64_t noisy, int64_t iterations, int64_t first_iterations,
                    double damping, double weight, double lim1, double lim2, double v_min,
                    double sat1, double sat2, double phi21, double phi22, int64_t qp_passes,
                    int64_t *capped, double max_dv, double max_dth)
{
    const int64_t n = 2 * pb->horizon, h = pb->horizon, rows = 2 * pb->n_pts * pb->horizon + 2;
    double *mem = malloc(sizeof(double) * (size_t)SD_WORK_DOUBLES(h, pb->n_pts));
    int64_t *imem = malloc(sizeof(int64_t) * (size_t)qp_ints(n));
    cplx *dp = malloc(sizeof(cplx) * (size_t)n);
    work wk;
    double x[4], y[4], y_prev[4], xh[4], xa[4], xb[4];
    double a0, w0, o1, o2, q1, q2, a1, a2, b1, b2, d1, tf;
    int64_t k, i, j, g, m, most, glo, g0;
    int fresh;
    if (mem == NULL || imem == NULL || dp == NULL) {
        free(mem);
        free(imem);
        free(dp);
        return -1;
    }
    wk.r = mem;
    wk.jac = wk.r + rows;
    wk.trial = wk.jac + rows * n;
    wk.lo = wk.trial + n;
    wk.hi = wk.lo + n;
    wk.g = wk.hi + n;
    wk.du = wk.g + n;
    wk.u = wk.du + n;
    wk.a = wk.u + n;
    wk.slack = wk.a + n * n;
    qp_layout(&wk, wk.slack + h, imem, n);
    wk.dp = dp;
    for (j = 0; j < 4; j++) x[j] = X[j];
    for (j = 0; j < 4; j++) y[j] = noisy ? x[j] + W[j] : x[j];
    sd_input(y, ref0, ref0 + 2, ref0 + 4, phi21, phi22, pb->period, &a0, &w0);
    for (i = 0; i < pb->horizon; i++) {
        wk.u[2 * i] = a0;
        wk.u[2 * i + 1] = w0;
    }
    *capped = gauss_newton(pb, y, wk.u, 0, first_iterations, damping, weight, lim1, lim2,
                           v_min, &wk, qp_passes, max_dv, max_dth);
    for (j = 0; j < 4; j++) y_prev[j] = y[j];
    o1 = pmin(pmax(wk.u[0], -sat1), sat1); /* the law's last output, U_{k-1} of (29) */
    o2 = pmin(pmax(wk.u[1], -sat2), sat2);
    if (!timed) {
        for (k = 0; k < n_steps; k++) {
            if (k > 0) {
                for (j = 0; j < 4; j++) y[j] = noisy ? x[j] + W[k * 4 + j] : x[j];
                zoh_state(pb->c, y_prev, o1, o2, pb->period, xh); /* (29) */
                for (i = 0; i < n - 2; i++) wk.u[i] = wk.u[i + 2]; /* the plan, shifted */
                *capped += gauss_newton(pb, xh, wk.u, k * pb->n_pts, iterations, damping,
                                        weight, lim1, lim2, v_min, &wk, qp_passes, max_dv,
                                        max_dth);
                for (j = 0; j < 4; j++) y_prev[j] = y[j];
                o1 = pmin(pmax(wk.u[0], -sat1), sat1);
                o2 = pmin(pmax(wk.u[1], -sat2), sat2);
            }
            U[k * 2] = o1;
            U[k * 2 + 1] = o2;
            zoh_state(pb->c, x, o1, o2, pb->period, x);
            for (j = 0; j < 4; j++) X[(k + 1) * 4 + j] = x[j];
        }
    } else {
        q1 = o1; /* the pending output */
        q2 = o2;
        a1 = o1; /* the applied input: U_0 until the first actuation */
        a2 = o2;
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
                    zoh_state(pb->c, y_prev, o1, o2, pb->period, xh);
                    for (i = 0; i < n - 2; i++) wk.u[i] = wk.u[i + 2];
                    *capped += gauss_newton(pb, xh, wk.u, k * pb->n_pts, iterations, damping,
                                            weight, lim1, lim2, v_min, &wk, qp_passes, max_dv,
                                            max_dth);
                    for (j = 0; j < 4; j++) y_prev[j] = (fresh || timed != 2) ? y[j] : xh[j];
                    o1 = pmin(pmax(wk.u[0], -sat1), sat1);
                    o2 = pmin(pmax(wk.u[1], -sat2), sat2);
                    q1 = o1;
                    q2 = o2;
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
    series c;
    int64_t b, failed = 0;
    c.sinc = coefficients;
    c.g = coefficients + N_SERIES;
    c.h = coefficients + 2 * N_SERIES;
    for (b = 0; b < n_loops; b++) {
        const int64_t rb = b < n_zref - 1 ? b : n_zref - 1;
        const double *pl = plan + (b < n_plan - 1 ? b : n_plan - 1) * 5;
        const double *sb = sat + (b < n_sat - 1 ? b : n_sat - 1) * 2;
        const double *w = noise + (b < n_noise - 1 ? b : n_noise - 1) * (n_steps + 1) * 4;
        const double *tb = tm + (b < n_tm - 1 ? b : n_tm - 1) * (timed ? (n_steps + 1) : 1)
                                    * TM_COLS;
        double *xsb = xs + (timed ? b * (n_steps + 1) * 4 : 0);
        problem pb;
        pb.zref = (const cplx *)(zref + 2 * rb * zlen);
        pb.zvel = (const cplx *)(zvel + 2 * rb * zvlen);
        pb.period = period;
        pb.terminal = terminal;
        pb.n_pts = n_pts;
        pb.horizon = horizon;
        pb.c = &c;
        if (run_loop(&pb, states + b * (n_steps + 1) * 4, inputs + b * n_steps * 2, xsb, tb,
                     timed, n_steps, ref0 + rb * 6, w, noisy, iterations, first_iterations, damping, weight,
                     pl[0], pl[1], pl[2], sb[0], sb[1], pl[3], pl[4], qp_passes, capped + b,
                     max_dv, max_dth) != 0)
            failed++;
    }
    return failed;
}
