/* One period of the multistep predictive SD law (P1): px_solve, the law's one step after its
 * estimate. Two texts include it:
 *
 *   - the host library of the law's extern (sdtrack.engine.c_predictive.solver_library),
 *     with PX_HOST defined: sdtrack_predictive_solve(in, out), which the one loop's kernels
 *     of the law link and call once per period, lane by lane (the law's state machine is
 *     traced: the estimate (29) by the plant's own hold step, the plan as law state, the
 *     preview as a per-step input row), and the reference engine calls through ctypes;
 *   - the deliverable sdtrack_law.c (sdtrack codegen), in sd_real (double or float), which
 *     calls px_solve with its constant options on the work arrays of its state (no heap)
 *     after the same estimate.
 *
 * The including text defines PX_COEF, the series coefficients (sdtrack.engine.zoh_series) as
 * literals of sd_real, before #include.
 *
 * sdtrack_predictive_solve's in[]: the options of px_options (9: H, M, the iteration counts,
 * the pass limit, the damping, the terminal weight, the trust region), the estimate x_hat
 * (4), first (1 at k = 0), the options of px_solve (9), the plan (2 H), the preview zref (x, y
 * pairs of z_d(t_k + j T / M), j = 0 ... H M) and zvel (pairs of z_d'(t_k + i T),
 * i = 0 ... H), as the deliverable's sdtrack_step reads it. Its out[]: the new plan (2 H),
 * U_k (the plan's first input within the actuator's limits: what the law sends and
 * estimates with next), then the subproblems stopped at the QP's pass limit (a status
 * count).
 *
 * At k = 0 the plan is the SD law's input (30)-(32) held over the horizon, refined by
 * first_iterations steps; after, the previous plan shifted by one period, refined by
 * iterations steps; the law's memory (its last sample and input, the plan) is the traced
 * law's state. */
#include "predictive_solver.c"

static const sd_real px_coef[3 * N_SERIES] = {PX_COEF};

/* The law's options that are not per loop: the horizon H and the points per period M, the
 * Gauss-Newton steps per period and at k = 0, the QP's pass limit (0: 4 (2 H) + 4), the
 * Levenberg-Marquardt damping, the terminal weight and the trust region per period. */
typedef struct {
    int64_t h, m, iterations, first_iterations, qp_passes;
    sd_real damping, terminal, max_dv, max_dth;
} px_options;

/* One period of the law: from the estimate x (x_hat_k), the options opt (L1, L2, V_min,
 * Phi_21, Phi_22, T, the effort weight, the actuator's limits S1, S2), the last plan
 * plan_in (unread when first), the preview zref and zvel (pairs, as above), the new plan
 * into plan_out (2 H; plan_out == plan_in is allowed) and U_k into u; work arrays mem
 * (SD_WORK_DOUBLES(H, M) reals), imem (SD_QP_INTS(2 H) int64s) and dp (2 H complex
 * numbers). Returns the subproblems stopped at the QP's pass limit. */
static int64_t px_solve(const px_options *o, const sd_real x[4], int first,
                        const sd_real opt[9], const sd_real *plan_in, const sd_real *zref,
                        const sd_real *zvel, sd_real *plan_out, sd_real u[2], sd_real *mem,
                        int64_t *imem, cplx *dp)
{
    const series c = {px_coef, px_coef + N_SERIES, px_coef + 2 * N_SERIES};
    const sd_real period = opt[5];
    const int64_t n = 2 * o->h;
    problem pb;
    work wk;
    int64_t i, capped;
    pb.zref = (const cplx *)(const void *)zref;
    pb.zvel = (const cplx *)(const void *)zvel;
    pb.period = period;
    pb.terminal = o->terminal;
    pb.n_pts = o->m;
    pb.horizon = o->h;
    pb.c = &c;
    work_layout(&wk, mem, imem, dp, o->h, o->m);
    if (first) { /* plan_start: the SD law's input (30)-(32) held over the horizon */
        sd_real a0, w0;
        sd_input(x, zref, zvel, zvel + 2, opt[3], opt[4], period, &a0, &w0);
        for (i = 0; i < o->h; i++) {
            plan_out[2 * i] = a0;
            plan_out[2 * i + 1] = w0;
        }
    } else { /* plan_step's warm start: the plan shifted by one period, its last input kept */
        for (i = 0; i < n - 2; i++) plan_out[i] = plan_in[i + 2];
        plan_out[n - 2] = plan_in[n - 2];
        plan_out[n - 1] = plan_in[n - 1];
    }
    capped = gauss_newton(&pb, x, plan_out, 0, first ? o->first_iterations : o->iterations,
                          o->damping, opt[6], opt[0], opt[1], opt[2], &wk, o->qp_passes,
                          o->max_dv, o->max_dth);
    u[0] = pmin(pmax(plan_out[0], -opt[7]), opt[7]); /* plan_remember's saturation */
    u[1] = pmin(pmax(plan_out[1], -opt[8]), opt[8]);
    return capped;
}

#ifdef PX_HOST
#include <stdlib.h>

/* The law's extern (see above), work arrays on the heap for the call. */
void sdtrack_predictive_solve(const double *in, double *out)
{
    const px_options o = {(int64_t)in[0], (int64_t)in[1], (int64_t)in[2], (int64_t)in[3],
                          (int64_t)in[4], in[5], in[6], in[7], in[8]};
    const double *a = in + 9;
    const int64_t n = 2 * o.h;
    double *mem = malloc(sizeof(double) * (size_t)SD_WORK_DOUBLES(o.h, o.m));
    int64_t *imem = malloc(sizeof(int64_t) * (size_t)SD_QP_INTS(n));
    cplx *dp = malloc(sizeof(cplx) * (size_t)n);
    int64_t i;
    if (mem == NULL || imem == NULL || dp == NULL) {
        for (i = 0; i < n + 2; i++) out[i] = NAN; /* reported as a diverged loop */
        out[n + 2] = 0.0;
    } else {
        const double *plan = a + 14, *zref = plan + n, *zvel = zref + 2 * (o.h * o.m + 1);
        out[n + 2] = (double)px_solve(&o, a, a[4] > 0.5, a + 5, plan, zref, zvel, out,
                                      out + n, mem, imem, dp);
    }
    free(mem);
    free(imem);
    free(dp);
}

/* The extern on n loops at once (the reference engine's call on a batch): row r of in
 * (n_in values) and of out (n_out values, the outputs and the count). */
void sdtrack_predictive_solve_rows(int64_t n, int64_t n_in, const double *in, int64_t n_out,
                                   double *out)
{
    int64_t r;
    for (r = 0; r < n; r++) sdtrack_predictive_solve(in + r * n_in, out + r * n_out);
}
#endif
