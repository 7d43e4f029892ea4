/* The multistep predictive SD law (P1) in the simulation: the solver of predictive_solver.c
 * as a state machine in the one loop of loop.c (sdtrack_kernel: the nominal loop and every
 * timing fault, as for the traced laws), and the solver's pieces exported for the bound,
 * the NMPC peer and the tests (sdtrack/engine/c_predictive.py). Work arrays are allocated
 * per loop (host code).
 *
 * Compiled alone, the loop integrates the law's model, the unicycle's exact step. A kernel
 * for a truth plant apart from the model (sdtrack.engine.c_predictive.truth_kernel_source)
 * defines PREDICTIVE_TRUTH, the truth's sizes (N_X, N_Y, MEAS, SPEED, POS_X, POS_Y) and,
 * after including this file, the truth's hold and the loop. */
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

/* The series coefficients of shape_functions, from sdtrack.engine.zoh_series. */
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

/* ---- the law in the one loop (engine/c/loop.c) ------------------------------------------ */

/* The run's context, what the law reads besides its parameters (sdtrack.engine.c_predictive
 * passes it as a ctypes Structure of the same fields): the loops' reference previews
 * zref (R, zlen) and zvel (R, zvlen) as complex128, ref0 (R, 3, 2), the series
 * coefficients, and the options every loop shares. */
typedef struct {
    const double *zref, *zvel, *ref0, *coefficients;
    int64_t n_zref, zlen, zvlen;
    double period, terminal, damping, weight, max_dv, max_dth;
    int64_t n_pts, horizon, iterations, first_iterations, qp_passes, predict_lost;
} run_context;

/* One loop's law: its work arrays (the plan in wk.u), its memory y_prev and out, the
 * subproblems stopped at the pass limit, and whether its arrays could be allocated. The
 * struct is copied by the loop; the arrays it points to are the loop's one plan. */
typedef struct {
    double *mem;
    int64_t *imem;
    cplx *dp;
    work wk;
    series c;
    problem pb;
    plan_options o;
    double y_prev[4], out[2];
    int64_t capped, failed;
} predictive_law;

#ifndef PREDICTIVE_TRUTH /* the loop integrates the law's model, the unicycle (25) */
#define N_X 4
#define N_Y 4
#define MEAS(j) (j)
#define SPEED 2
#define POS_X 0
#define POS_Y 1
#endif /* else the kernel that includes this file defines them and the truth's hold */
#define N_U 2
#define N_P 7 /* L1, L2, V_min, phi21, phi22, the saturation's two limits */
#define REF_T double
#define PAR_T double
#define W 1
#define UNIT(name) name##_1
#define LAW_IN_PLACE
#define LAW_FINISH
typedef struct {
    predictive_law s[W];
} law_state;

/* The loop's law ready to step: the problem and options of loop b (the pointers into its
 * preview and to the series, which the copies of the struct do not carry). */
static void law_bind(predictive_law *p, const run_context *cx, const double P[N_P][W],
                     int l, int64_t b)
{
    const int64_t rb = b < cx->n_zref - 1 ? b : cx->n_zref - 1;
    p->c = series_of(cx->coefficients);
    p->pb = problem_of(cx->zref + 2 * rb * cx->zlen, cx->zvel + 2 * rb * cx->zvlen,
                       cx->period, cx->terminal, cx->n_pts, cx->horizon, &p->c);
    p->o.damping = cx->damping;
    p->o.weight = cx->weight;
    p->o.lim1 = P[0][l];
    p->o.lim2 = P[1][l];
    p->o.v_min = P[2][l];
    p->o.phi21 = P[3][l];
    p->o.phi22 = P[4][l];
    p->o.sat1 = P[5][l];
    p->o.sat2 = P[6][l];
    p->o.max_dv = cx->max_dv;
    p->o.max_dth = cx->max_dth;
    p->o.iterations = cx->iterations;
    p->o.first_iterations = cx->first_iterations;
    p->o.qp_passes = cx->qp_passes;
}

/* k = 0: the work arrays allocated, plan_start on the first sample. */
static void UNIT(law_init)(const double Y[N_Y][W], const double RK[N_REF][W],
                           const double RK1[N_REF][W], const double P[N_P][W],
                           const double TI[N_TM][W], law_state *SN, double UN[N_U][W],
                           const void *ctx, const int64_t b[W], int64_t k)
{
    const run_context *cx = (const run_context *)ctx;
    const int64_t n = 2 * cx->horizon;
    int l, j;
    for (l = 0; l < W; l++) {
        predictive_law *p = &SN->s[l];
        const int64_t rb = b[l] < cx->n_zref - 1 ? b[l] : cx->n_zref - 1;
        double y[4];
        memset(p, 0, sizeof *p);
        p->mem = malloc(sizeof(double) * (size_t)SD_WORK_DOUBLES(cx->horizon, cx->n_pts));
        p->imem = malloc(sizeof(int64_t) * (size_t)qp_ints(n));
        p->dp = malloc(sizeof(cplx) * (size_t)n);
        law_bind(p, cx, P, l, b[l]);
        if (p->mem == NULL || p->imem == NULL || p->dp == NULL) {
            p->failed = 1;
            UN[0][l] = UN[1][l] = NAN;
            continue;
        }
        work_layout(&p->wk, p->mem, p->imem, p->dp, cx->horizon, cx->n_pts);
        for (j = 0; j < 4; j++) y[j] = Y[j][l];
        p->capped += plan_start(&p->pb, &p->wk, &p->o, y, cx->ref0 + rb * 6, p->y_prev,
                                p->out);
        UN[0][l] = p->out[0];
        UN[1][l] = p->out[1];
    }
    (void)RK; (void)RK1; (void)TI; (void)k;
}

/* k >= 1: plan_step from the sample (or, on a lost one with lost_samples = "predict", the
 * law's own estimate); a step the board does not run leaves the law as it is. */
static void UNIT(law_step)(const double Y[N_Y][W], const double RK[N_REF][W],
                           const double RK1[N_REF][W], const double P[N_P][W],
                           const law_state *S, const double TI[N_TM][W], law_state *SN,
                           double UN[N_U][W], const void *ctx, const int64_t b[W], int64_t k)
{
    const run_context *cx = (const run_context *)ctx;
    int l, j;
    for (l = 0; l < W; l++) {
        predictive_law *p = &SN->s[l];
        double y[4];
        if (S != SN) *p = S->s[l];
        if (!p->failed && TI[TM_RUN][l] > 0.5) {
            law_bind(p, cx, P, l, b[l]);
            work_layout(&p->wk, p->mem, p->imem, p->dp, cx->horizon, cx->n_pts);
            for (j = 0; j < 4; j++) y[j] = Y[j][l];
            p->capped += plan_step(&p->pb, &p->wk, &p->o, y,
                                   TI[TM_FRESH][l] <= 0.5 && cx->predict_lost, k * cx->n_pts,
                                   p->y_prev, p->out);
        }
        UN[0][l] = p->failed ? NAN : p->out[0];
        UN[1][l] = p->failed ? NAN : p->out[1];
    }
    (void)RK; (void)RK1;
}

static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)
{
    int l;
    for (l = 0; l < W; l++)
        if (ran[l]) S->s[l] = SN->s[l];
}

/* counts (B, 2): the subproblems stopped at the pass limit, and 1 for a loop whose work
 * arrays could not be allocated. */
static void UNIT(law_counts)(law_state *SN, int64_t *counts, const int64_t b[W], int nl)
{
    int l;
    for (l = 0; l < nl; l++) {
        counts[b[l] * 2] += SN->s[l].capped;
        counts[b[l] * 2 + 1] = SN->s[l].failed;
        SN->s[l].capped = 0;
    }
}

static void UNIT(law_finish)(law_state *S, int nl)
{
    int l;
    for (l = 0; l < W; l++) {
        free(S->s[l].mem);
        free(S->s[l].imem);
        free(S->s[l].dp);
    }
    (void)nl;
}

#ifndef PREDICTIVE_TRUTH
/* The plant: the unicycle's exact ZOH step (25), the series coefficients in hp (shared by
 * every loop: hs = 0). */
typedef struct {
    const double *coefficients;
} UNIT(hold_par);

static void UNIT(hold_load)(const double *hp, int64_t hs, const int64_t b[W], UNIT(hold_par) *H)
{
    H->coefficients = hp;
    (void)hs;
    (void)b;
}

static void UNIT(hold)(double X[N_X][W], const double UA[N_U][W], const double TAU[W],
                       const UNIT(hold_par) *H)
{
    const series c = series_of(H->coefficients);
    double x[4];
    int l, j;
    for (l = 0; l < W; l++) {
        for (j = 0; j < 4; j++) x[j] = X[j][l];
        zoh_state(&c, x, UA[0][l], UA[1][l], TAU[l], x);
        for (j = 0; j < 4; j++) X[j][l] = x[j];
    }
}

#include "loop.c"
#define KERNEL_FULL kernel_block_1
#define KERNEL_FULL_W 1
#include "loop_export.c"
#endif
