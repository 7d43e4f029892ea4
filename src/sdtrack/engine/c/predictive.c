/* The solver of the multistep predictive SD law (P1), predictive_solver.c, its pieces
 * exported for the bound, the NMPC peer and the tests (sdtrack/engine/c_predictive.py),
 * work arrays allocated per call (host code). The law itself runs in the one loop through
 * predictive_extern.c (sdtrack/laws/predictive.py). */
#include <stdlib.h>
#include <string.h>

#include "predictive_solver.c"

/* The exact ZOH step of (25) from the solver's moments (the tests' oracle of them). */
static void zoh_state(const series *c, const sd_real x[4], sd_real a, sd_real w, sd_real tau,
                      sd_real out[4])
{
    cplx j0, j1, j2, d;
    zoh_moments(c, x[3], w, tau, &j0, &j1, &j2);
    d = cadd(rmul(x[2], j0), rmul(a, j1));
    out[0] = x[0] + d.re;
    out[1] = x[1] + d.im;
    out[2] = x[2] + a * tau;
    out[3] = x[3] + w * tau;
}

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
