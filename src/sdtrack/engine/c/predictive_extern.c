/* One period of the multistep predictive SD law (P1): px_solve, the law's one step after its
 * estimate. Two texts include it:
 *
 *   - the extern of the one loop (sdtrack.laws.predictive.solve_extern), with PX_SYMBOL
 *     defined: the law's state machine is traced (the estimate (29) by the plant's own hold
 *     step, the plan as law state, the preview as a per-step input row) and calls
 *     PX_SYMBOL(in, out) once per period, lane by lane, in double, work arrays on the stack
 *     (on the heap past 256 kB);
 *   - the deliverable sdtrack_law.c (sdtrack codegen), in sd_real (double or float), which
 *     calls px_solve on the work arrays of its state (no heap) after the same estimate.
 *
 * The including text defines, before #include:
 *
 *   PX_SYMBOL                      (the extern only) the function's name
 *   PX_H, PX_M                     the horizon H and the points per period M (literals)
 *   PX_ITERATIONS, PX_FIRST        Gauss-Newton steps per period, and at k = 0
 *   PX_QP_PASSES                   the QP's pass limit (0: 4 (2 H) + 4)
 *   PX_DAMPING, PX_TERMINAL, PX_MAX_DV, PX_MAX_DTH   the solver's options
 *   PX_COEF                        the series coefficients (sdtrack.engine.zoh_series), as
 *                                  literals of sd_real
 *
 * The extern's in[]: the estimate x_hat (4), first (1 at k = 0), the options of px_solve
 * (9), the plan (2 H), the preview zref (x, y pairs of z_d(t_k + j T / M), j = 0 ... H M) and
 * zvel (pairs of z_d'(t_k + i T), i = 0 ... H), as the deliverable's sdtrack_step reads it.
 * Its out[]: the new plan (2 H), U_k (the plan's first input within the actuator's limits:
 * what the law sends and estimates with next), then the subproblems stopped at the QP's
 * pass limit (a status count).
 *
 * At k = 0 the plan is the SD law's input (30)-(32) held over the horizon, refined by
 * PX_FIRST steps; after, the previous plan shifted by one period, refined by PX_ITERATIONS
 * steps: plan_start and plan_step of predictive_solver.c without their memory, which is the
 * traced law's. */
#include "predictive_solver.c"

#define PX_N (2 * PX_H)
#define PX_PLAN 14
#define PX_ZREF (PX_PLAN + PX_N)
#define PX_ZVEL (PX_ZREF + 2 * (PX_H * PX_M + 1))
#define PX_WORK SD_WORK_DOUBLES(PX_H, PX_M)
#define PX_IWORK SD_QP_INTS(PX_N)

static const sd_real px_coef[3 * N_SERIES] = {PX_COEF};

/* One period of the law: from the estimate x (x_hat_k), the options opt (L1, L2, V_min,
 * Phi_21, Phi_22, T, the effort weight, the actuator's limits S1, S2), the last plan
 * plan_in (unread when first), the preview zref and zvel (pairs, as above), the new plan
 * into plan_out (2 H; plan_out == plan_in is allowed) and U_k into u; work arrays mem
 * (PX_WORK reals), imem (PX_IWORK int64s) and dp (2 H complex numbers). Returns the
 * subproblems stopped at the QP's pass limit. */
static int64_t px_solve(const sd_real x[4], int first, const sd_real opt[9],
                        const sd_real *plan_in, const sd_real *zref, const sd_real *zvel,
                        sd_real *plan_out, sd_real u[2], sd_real *mem, int64_t *imem,
                        cplx *dp)
{
    const series c = {px_coef, px_coef + N_SERIES, px_coef + 2 * N_SERIES};
    const sd_real period = opt[5];
    problem pb;
    work wk;
    int64_t i, capped;
    pb.zref = (const cplx *)(const void *)zref;
    pb.zvel = (const cplx *)(const void *)zvel;
    pb.period = period;
    pb.terminal = PX_TERMINAL;
    pb.n_pts = PX_M;
    pb.horizon = PX_H;
    pb.c = &c;
    work_layout(&wk, mem, imem, dp, PX_H, PX_M);
    if (first) { /* plan_start: the SD law's input (30)-(32) held over the horizon */
        sd_real a0, w0;
        sd_input(x, zref, zvel, zvel + 2, opt[3], opt[4], period, &a0, &w0);
        for (i = 0; i < PX_H; i++) {
            plan_out[2 * i] = a0;
            plan_out[2 * i + 1] = w0;
        }
    } else { /* plan_step's warm start: the plan shifted by one period, its last input kept */
        for (i = 0; i < PX_N - 2; i++) plan_out[i] = plan_in[i + 2];
        plan_out[PX_N - 2] = plan_in[PX_N - 2];
        plan_out[PX_N - 1] = plan_in[PX_N - 1];
    }
    capped = gauss_newton(&pb, x, plan_out, 0, first ? PX_FIRST : PX_ITERATIONS, PX_DAMPING,
                          opt[6], opt[0], opt[1], opt[2], &wk, PX_QP_PASSES, PX_MAX_DV,
                          PX_MAX_DTH);
    u[0] = pmin(pmax(plan_out[0], -opt[7]), opt[7]); /* plan_remember's saturation */
    u[1] = pmin(pmax(plan_out[1], -opt[8]), opt[8]);
    return capped;
}

#ifdef PX_SYMBOL
#include <stdlib.h>

void PX_SYMBOL(const double *in, double *out)
{
#if PX_WORK <= 32768 /* up to 256 kB on the stack; larger horizons on the heap */
    double mem[PX_WORK];
    int64_t imem[PX_IWORK];
    cplx dp[PX_N];
    out[PX_N + 2] = (double)px_solve(in, in[4] > 0.5, in + 5, in + PX_PLAN, in + PX_ZREF,
                                     in + PX_ZVEL, out, out + PX_N, mem, imem, dp);
#else
    double *mem = malloc(sizeof(double) * (size_t)PX_WORK);
    int64_t *imem = malloc(sizeof(int64_t) * (size_t)PX_IWORK);
    cplx *dp = malloc(sizeof(cplx) * (size_t)PX_N);
    int i;
    if (mem == NULL || imem == NULL || dp == NULL) {
        for (i = 0; i < PX_N + 2; i++) out[i] = NAN; /* reported as a diverged loop */
        out[PX_N + 2] = 0.0;
    } else {
        out[PX_N + 2] = (double)px_solve(in, in[4] > 0.5, in + 5, in + PX_PLAN, in + PX_ZREF,
                                         in + PX_ZVEL, out, out + PX_N, mem, imem, dp);
    }
    free(mem);
    free(imem);
    free(dp);
#endif
}
#endif
