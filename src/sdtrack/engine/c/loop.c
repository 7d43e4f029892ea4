/* The one sampled-data loop in C: the twin of run_loop in sdtrack/engine/codegen.py (the
 * Python reference loop), sampler -> noise -> law -> saturation -> hold -> plant, nominal or
 * under a timing table, with the metrics-only accumulators.
 *
 * It is written once, in lane form: the loops of a batch are taken W at a time and every
 * per-loop value is an array of W lanes. The file that includes it (the C engine's kernel,
 * written by sdtrack/engine/c_lanes.py for float64 or c_fixed.py for fixed point, and SIL's
 * loop around a deliverable) defines, before each #include:
 *
 *   W                      the lanes of a block (8 or 1)
 *   UNIT(name)             the block's name for a function (name ## _8)
 *   N_X, N_U, N_P          states, inputs, law parameters (N_P >= 1)
 *   N_Y, MEAS(j)           (optional) the law's samples and the state each reads, for a
 *                          truth plant apart from the law's model (default: N_X, j)
 *   SPEED, POS_X, POS_Y    the states of the speed and of the position
 *   REF_T, PAR_T           the element types of the reference and of the parameters
 *                          (double in float64; int64_t raw values in fixed point)
 *   law_state              the law's state for W lanes (a struct: copied by assignment)
 *   UNIT(law_init)(Y, RK, RK1, P, TI, SN, UN, ctx, b, k),
 *   UNIT(law_step)(Y, RK, RK1, P, S, TI, SN, UN, ctx, b, k)
 *                          the law's state machine: the samples Y, the reference rows at t_k
 *                          and t_{k+1}, the parameters, the step's timing row TI (in the
 *                          nominal loop: fresh and run, nothing else), the state S in, SN
 *                          out, the outputs UN (in input units); ctx is the run's context
 *                          (SIL's record and preview for the deliverable it runs; NULL for
 *                          the traced laws), b the lanes' loops, k the step
 *   UNIT(law_finish)(S, nl)     the law's resources released at the end of a block, with
 *                          LAW_FINISH defined (a law that holds none leaves both out)
 *   UNIT(law_keep)(ran, SN, S)   S = SN in the lanes where ran
 *   UNIT(law_counts)(SN, counts, b, nl)   the law's counters of the last call (overflows,
 *                          its externs' status counts: the predictive law's capped
 *                          subproblems) into the loops' counts, and zero them in SN
 *   LAW_IN_PLACE           (optional) law_step may be called with S == SN, and the state
 *                          keeps counting: the nominal loop then steps it in place and takes
 *                          its counts once, at the end
 *   UNIT(hold_par)         the hold's parameters of a block's lanes (a struct)
 *   UNIT(hold_load)(hp, hs, b, H)   H from the hold's parameters hp, a row of hs values per
 *                          loop (hs = 0: one row shared by all loops), for the lanes' loops
 *                          b (once per block)
 *   UNIT(hold)(X, UA, TAU, H)   the plant over a hold of TAU[l] with UA held
 *
 * with engine/c/loop.h (its constants and the metrics-only accumulators) included once
 * before. Every operation on a value is the reference loop's, in its order (the C engine's
 * bits are the reference's, tests/test_engine.py, tests/test_timing.py). */


#ifndef N_Y /* the law samples every state (a kernel that leaves N_Y out: its own model) */
#define N_Y N_X
#define MEAS(j) (j)
#endif

#ifndef LAW_FINISH
static void UNIT(law_finish)(law_state *S, int nl)
{
    (void)S; (void)nl; /* the law holds nothing beyond its state */
}
#endif

/* out[j][l] = tab[(row[l] (N + 1) + k) width + j]: the rows of step k of per-loop tables. */
static void UNIT(load_rows)(const double *tab, const int64_t *row, int64_t n_steps, int64_t k,
                            int width, double out[][W])
{
    int l, j;
    for (l = 0; l < W; l++)
        for (j = 0; j < width; j++) out[j][l] = tab[(row[l] * (n_steps + 1) + k) * width + j];
}

static void UNIT(load_ref)(const REF_T *ref, const int64_t *row, int64_t n_steps, int64_t k,
                           REF_T out[N_REF][W])
{
    int l, j;
    for (l = 0; l < W; l++)
        for (j = 0; j < N_REF; j++) out[j][l] = ref[(row[l] * (n_steps + 1) + k) * N_REF + j];
}

/* The saturation of the reference loop (M.clip): min(max(u, -L), L), NaN passing. */
static double UNIT(clip)(double u, double lim)
{
    const double m = -lim > u ? -lim : u;
    return lim < m ? lim : m;
}

/* One block of lanes under its timing tables tm (n_tm, N + 1, N_TM): the timed loop of
 * codegen._timed_lines. Per step: a late output may be written at the release s_k (pre);
 * the law runs (or its state and output are discarded, run) on the sample, or on the
 * previous one if it is lost (fresh); the applied input is held d1, the pending output
 * reaches the plant (apply), and that is held d2. The states at the grid instants g T inside
 * the step are held from the start of the segment that holds them; those after the last
 * sample, from it, one instant to the next. */
static void UNIT(timed_block)(int nl, const int64_t b[W], const int64_t rr[W],
                              const int64_t tr[W], int64_t n_steps, double X[N_X][W],
                              const PAR_T P[N_P][W], const double L[N_U][W], const REF_T *ref,
                              const double *ref_pos, const double *noise, int64_t noisy,
                              double period, const UNIT(hold_par) *H, const double *tm,
                              double *states, double *inputs, int64_t keep, double *acc,
                              int64_t track, int64_t steady_k, double *xs, int64_t *counts,
                              const void *ctx)
{
    double Y[N_Y][W], UN[N_U][W], Q[N_U][W], A[N_U][W], AA[N_U][W], AT[N_U][W];
    double XA[N_X][W], XB[N_X][W], XT[N_X][W], TK[N_TM][W], TT[W], TF[W];
    REF_T RK[N_REF][W], RK1[N_REF][W];
    law_state S, SN;
    int64_t glo[W], g0[W], k, g, gmin;
    int ins[W], ran[W], mg = 0, m, l, j;
    UNIT(load_ref)(ref, rr, n_steps, 0, RK);
    UNIT(load_ref)(ref, rr, n_steps, 1, RK1);
    UNIT(load_rows)(tm, tr, n_steps, 0, N_TM, TK);
    for (j = 0; j < N_Y; j++)
        for (l = 0; l < W; l++)
            Y[j][l] = noisy ? X[MEAS(j)][l] + noise[b[l] * (n_steps + 1) * N_Y + j]
                            : X[MEAS(j)][l];
    UNIT(law_init)(Y, RK, RK1, P, TK, &SN, UN, ctx, b, 0);
    UNIT(law_counts)(&SN, counts, b, nl);
    S = SN;
    for (j = 0; j < N_U; j++)
        for (l = 0; l < W; l++) {
            Q[j][l] = UNIT(clip)(UN[j][l], L[j][l]); /* the pending output */
            A[j][l] = Q[j][l]; /* the applied input: U_0 until the first actuation */
        }
    for (l = 0; l < W; l++) { /* grid instants one step may hold; the next one */
        if ((int)TK[TM_GRID][l] > mg) mg = (int)TK[TM_GRID][l];
        glo[l] = 1;
    }
    for (k = 0; k < n_steps; k++) {
        UNIT(load_rows)(tm, tr, n_steps, k, N_TM, TK);
        if (k > 0) {
            UNIT(load_ref)(ref, rr, n_steps, k, RK);
            UNIT(load_ref)(ref, rr, n_steps, k + 1, RK1);
            for (j = 0; j < N_U; j++)
                for (l = 0; l < W; l++) A[j][l] = TK[TM_PRE][l] > 0.5 ? Q[j][l] : A[j][l];
            for (j = 0; j < N_Y; j++)
                for (l = 0; l < W; l++) {
                    const double yn = noisy ? X[MEAS(j)][l] + noise[(b[l] * (n_steps + 1) + k)
                                                                    * N_Y + j] : X[MEAS(j)][l];
                    Y[j][l] = TK[TM_FRESH][l] > 0.5 ? yn : Y[j][l];
                }
            UNIT(law_step)(Y, RK, RK1, P, &S, TK, &SN, UN, ctx, b, k);
            UNIT(law_counts)(&SN, counts, b, nl);
            for (l = 0; l < W; l++) ran[l] = TK[TM_RUN][l] > 0.5;
            UNIT(law_keep)(ran, &SN, &S);
            for (j = 0; j < N_U; j++)
                for (l = 0; l < W; l++) {
                    const double qn = UNIT(clip)(UN[j][l], L[j][l]);
                    Q[j][l] = ran[l] ? qn : Q[j][l];
                }
        }
        if (xs)
            for (l = 0; l < nl; l++)
                for (j = 0; j < N_X; j++) xs[(b[l] * (n_steps + 1) + k) * N_X + j] = X[j][l];
        memcpy(XA, X, sizeof XA);
        memcpy(AA, A, sizeof AA);
        for (l = 0; l < W; l++) TT[l] = TK[TM_D1][l];
        UNIT(hold)(X, A, TT, H);
        memcpy(XB, X, sizeof XB);
        for (j = 0; j < N_U; j++)
            for (l = 0; l < W; l++) A[j][l] = TK[TM_APPLY][l] > 0.5 ? Q[j][l] : A[j][l];
        for (l = 0; l < W; l++) TT[l] = TK[TM_D2][l];
        UNIT(hold)(X, A, TT, H);
        memcpy(g0, glo, sizeof g0);
        for (m = 0; m < mg; m++) { /* the grid instants in [s_k, s_{k+1}) */
            for (l = 0; l < W; l++) {
                const int64_t gl = g0[l] + m;
                const double tau = (double)(gl - k) * period - TK[TM_OFFSET][l];
                const int inb = tau >= TK[TM_D1][l];
                const double next = tm[(tr[l] * (n_steps + 1) + k + 1) * N_TM + TM_OFFSET];
                ins[l] = gl <= n_steps && (double)(gl - k - 1) * period - next < 0.0;
                for (j = 0; j < N_X; j++) XT[j][l] = inb ? XB[j][l] : XA[j][l];
                for (j = 0; j < N_U; j++) AT[j][l] = inb ? A[j][l] : AA[j][l];
                TT[l] = inb ? tau - TK[TM_D1][l] : tau;
            }
            UNIT(hold)(XT, AT, TT, H);
            for (l = 0; l < nl; l++) {
                if (!ins[l]) continue;
                if (keep)
                    for (j = 0; j < N_X; j++)
                        states[(b[l] * (n_steps + 1) + g0[l] + m) * N_X + j] = XT[j][l];
                if (track)
                    track_state(acc + b[l] * (5 + N_U), XT[POS_X][l], XT[POS_Y][l],
                                XT[SPEED][l], ref_pos + rr[l] * (n_steps + 1) * 2, g0[l] + m,
                                steady_k);
            }
            for (l = 0; l < W; l++) glo[l] += ins[l] ? 1 : 0;
        }
        for (l = 0; l < nl; l++) {
            if (keep)
                for (j = 0; j < N_U; j++) inputs[(b[l] * n_steps + k) * N_U + j] = A[j][l];
            if (track)
                for (j = 0; j < N_U; j++) track_input(acc + b[l] * (5 + N_U), j, A[j][l]);
        }
    }
    if (xs)
        for (l = 0; l < nl; l++)
            for (j = 0; j < N_X; j++) xs[(b[l] * (n_steps + 1) + n_steps) * N_X + j] = X[j][l];
    UNIT(load_rows)(tm, tr, n_steps, n_steps, N_TM, TK);
    gmin = glo[0];
    for (l = 1; l < W; l++) gmin = glo[l] < gmin ? glo[l] : gmin;
    for (l = 0; l < W; l++) TF[l] = 0.0 * TK[TM_OFFSET][l]; /* X: held from s_N, on */
    for (g = gmin; g <= n_steps; g++) { /* the instants after the last sample */
        memcpy(XT, X, sizeof XT);
        for (l = 0; l < W; l++)
            TT[l] = ((double)(g - n_steps) * period - TK[TM_OFFSET][l]) - TF[l];
        UNIT(hold)(XT, A, TT, H);
        for (l = 0; l < nl; l++) {
            if (g < glo[l]) continue;
            if (keep)
                for (j = 0; j < N_X; j++)
                    states[(b[l] * (n_steps + 1) + g) * N_X + j] = XT[j][l];
            if (track)
                track_state(acc + b[l] * (5 + N_U), XT[POS_X][l], XT[POS_Y][l], XT[SPEED][l],
                            ref_pos + rr[l] * (n_steps + 1) * 2, g, steady_k);
        }
        for (l = 0; l < W; l++) {
            if (g < glo[l]) continue;
            for (j = 0; j < N_X; j++) X[j][l] = XT[j][l];
            TF[l] = (double)(g - n_steps) * period - TK[TM_OFFSET][l];
        }
    }
    UNIT(law_finish)(&S, nl);
}

/* Loops [lo, n_loops) of the batch, W at a time: the nominal loop, or timed_block when
 * timed (see sdtrack_kernel in loop_export.c). */
static void UNIT(kernel_block)(int64_t lo, int64_t n_loops, int64_t n_steps, const double *x0,
                               const REF_T *ref, int64_t n_ref, const double *ref_pos,
                               const PAR_T *par, int64_t n_par, const double *hp,
                               int64_t hs, const double *lim, int64_t n_lim, const double *noise,
                               int64_t noisy, double period, double *states, double *inputs,
                               int64_t keep, double *acc, int64_t track, int64_t steady_k,
                               const double *tm, int64_t n_tm, int64_t timed, double *xs,
                               int64_t *counts, const void *ctx)
{
    int64_t b0;
    for (b0 = lo; b0 < n_loops; b0 += W) {
        double X[N_X][W], Y[N_Y][W], UN[N_U][W], UA[N_U][W], L[N_U][W];
        double TAU[W], TI[N_TM][W];
        PAR_T P[N_P][W];
        REF_T RK[N_REF][W], RK1[N_REF][W];
        UNIT(hold_par) H;
        law_state S, SN;
        int64_t b[W], rr[W], tr[W];
        int64_t k;
        int l, j;
        const int nl = n_loops - b0 < W ? (int)(n_loops - b0) : W;
        for (l = 0; l < W; l++) {
            b[l] = b0 + l < n_loops ? b0 + l : n_loops - 1; /* padding lanes repeat */
            rr[l] = b[l] < n_ref - 1 ? b[l] : n_ref - 1;
            tr[l] = b[l] < n_tm - 1 ? b[l] : n_tm - 1;
            TAU[l] = period;
            for (j = 0; j < N_TM; j++) TI[j][l] = 0.0;
            TI[TM_FRESH][l] = 1.0; /* the nominal loop: every sample fresh, every run kept */
            TI[TM_RUN][l] = 1.0;
            for (j = 0; j < N_X; j++) X[j][l] = x0[b[l] * N_X + j];
            for (j = 0; j < N_P; j++)
                P[j][l] = par[(b[l] < n_par - 1 ? b[l] : n_par - 1) * N_P + j];
            for (j = 0; j < N_U; j++)
                L[j][l] = lim[(b[l] < n_lim - 1 ? b[l] : n_lim - 1) * N_U + j];
            if (track && b0 + l < n_loops)
                track_state(acc + b[l] * (5 + N_U), X[POS_X][l], X[POS_Y][l], X[SPEED][l],
                            ref_pos + rr[l] * (n_steps + 1) * 2, 0, steady_k);
        }
        UNIT(hold_load)(hp, hs, b, &H);
        if (timed) {
            UNIT(timed_block)(nl, b, rr, tr, n_steps, X, P, L, ref, ref_pos, noise, noisy,
                              period, &H, tm, states, inputs, keep, acc, track, steady_k, xs,
                              counts, ctx);
            continue;
        }
        for (k = 0; k < n_steps; k++) {
            UNIT(load_ref)(ref, rr, n_steps, k, RK);
            UNIT(load_ref)(ref, rr, n_steps, k + 1, RK1);
            for (j = 0; j < N_Y; j++)
                for (l = 0; l < W; l++)
                    Y[j][l] = noisy ? X[MEAS(j)][l] + noise[(b[l] * (n_steps + 1) + k) * N_Y + j]
                                    : X[MEAS(j)][l];
#ifdef LAW_IN_PLACE /* the law steps its state in place: no copy, counts taken at the end */
            if (k == 0) {
                UNIT(law_init)(Y, RK, RK1, P, TI, &S, UN, ctx, b, k);
            } else {
                UNIT(law_step)(Y, RK, RK1, P, &S, TI, &S, UN, ctx, b, k);
            }
#else
            if (k == 0) {
                UNIT(law_init)(Y, RK, RK1, P, TI, &SN, UN, ctx, b, k);
            } else {
                UNIT(law_step)(Y, RK, RK1, P, &S, TI, &SN, UN, ctx, b, k);
            }
            UNIT(law_counts)(&SN, counts, b, nl);
            S = SN;
#endif
            for (j = 0; j < N_U; j++)
                for (l = 0; l < W; l++) UA[j][l] = UNIT(clip)(UN[j][l], L[j][l]);
            UNIT(hold)(X, UA, TAU, &H);
            for (l = 0; l < nl; l++) {
                if (keep) {
                    for (j = 0; j < N_U; j++) inputs[(b[l] * n_steps + k) * N_U + j] = UA[j][l];
                    for (j = 0; j < N_X; j++)
                        states[(b[l] * (n_steps + 1) + k + 1) * N_X + j] = X[j][l];
                }
                if (track) {
                    for (j = 0; j < N_U; j++) track_input(acc + b[l] * (5 + N_U), j, UA[j][l]);
                    track_state(acc + b[l] * (5 + N_U), X[POS_X][l], X[POS_Y][l], X[SPEED][l],
                                ref_pos + rr[l] * (n_steps + 1) * 2, k + 1, steady_k);
                }
            }
        }
#ifdef LAW_IN_PLACE
        if (n_steps > 0) UNIT(law_counts)(&S, counts, b, nl);
#endif
        if (n_steps > 0) UNIT(law_finish)(&S, nl);
        (void)SN;
    }
}
