/* SIL: the deliverable sdtrack_law.c (compiled as it is shipped, linked beside this file) as
 * the law of the one loop, engine/c/loop.c, on W = 1 lane of sdtrack_state, through its own
 * API: sdtrack_init, sdtrack_set_timestamps and sdtrack_step_f64 (in fixed point its halves
 * sdtrack_quantize and sdtrack_step, to see the raw values), or the predictive law's
 * sdtrack_start and sdtrack_step. The including file defines loop.c's sizes, SIL_TI_COLUMNS
 * (the timing table's column of each of the header's SDTRACK_NTI timestamps) and in fixed
 * point sil_lsb[N_U] (each output's LSB). ctx is a sil_context: for a fixed-point law the
 * record of each step k (the raw values the law read and wrote, what PIL sends the board and
 * expects back, and whether the loop kept the step); for the predictive law the run's
 * reference preview in the law's real type, from which step k reads its window. */
#if W != 1
#error "the deliverable runs one loop at a time: W must be 1"
#endif

typedef struct {
    double *y, *ref, *ti, *u, *run; /* (N, N_Y), (N, 2, NDER, NZ), (N, NTI), (N, N_U), (N) */
#ifdef SDTRACK_H
    const sdtrack_real *zref; /* z_d(j T / M), j = 0 ... (N + H) M, as (x, y) pairs */
    const sdtrack_real *zvel; /* z_d'(i T), i = 0 ... N + H, as (x, y) pairs */
#endif
} sil_context;

#define LAW_IN_PLACE
typedef struct {
    sdtrack_state s[W];
} law_state;

static void sil_call(sdtrack_state *s, const double Y[N_Y][W], const REF_T RK[N_REF][W],
                     const REF_T RK1[N_REF][W], const double TI[N_TM][W], double UN[N_U][W],
                     const sil_context *cx, int64_t k, int ran)
{
#ifdef SDTRACK_H /* the predictive law: a step the board does not run leaves it as it is */
    sdtrack_real y[SDTRACK_NX], u[SDTRACK_NU];
    int j;
    for (j = 0; j < SDTRACK_NX; j++) y[j] = (sdtrack_real)Y[j][0];
    if (k == 0)
        sdtrack_start(s, y, cx->zref, cx->zvel, u);
    else if (ran)
        sdtrack_step(s, y, cx->zref + 2 * k * SDTRACK_M, cx->zvel + 2 * k, u);
    for (j = 0; j < N_U; j++) UN[j][0] = (double)s->out[j];
    (void)RK; (void)RK1;
#else
    double y[N_Y], ref[2][SDTRACK_NDER][SDTRACK_NZ], u[N_U];
    int j, m;
    for (j = 0; j < N_Y; j++) y[j] = Y[j][0];
    for (j = 0; j < SDTRACK_NDER; j++)
        for (m = 0; m < SDTRACK_NZ; m++) {
            ref[0][j][m] = RK[j * SDTRACK_NZ + m][0];
            ref[1][j][m] = RK1[j * SDTRACK_NZ + m][0];
        }
#ifdef SDTRACK_NTI
    {
        static const int col[SDTRACK_NTI] = SIL_TI_COLUMNS;
        double ti[SDTRACK_NTI];
        for (j = 0; j < SDTRACK_NTI; j++) ti[j] = TI[col[j]][0];
        sdtrack_set_timestamps(s, ti);
#if SDTRACK_FIXED_POINT
        for (j = 0; j < SDTRACK_NTI; j++) cx->ti[k * SDTRACK_NTI + j] = (double)s->ti[j];
#endif
    }
#endif
#if SDTRACK_FIXED_POINT /* the raw values recorded */
    {
        sdtrack_raw yr[N_Y], rr[2][SDTRACK_NDER][SDTRACK_NZ], ur[N_U];
        int i;
        double *r = cx->ref + k * 2 * SDTRACK_NDER * SDTRACK_NZ;
        sdtrack_quantize(s, y, (const double (*)[SDTRACK_NDER][SDTRACK_NZ])ref, yr, rr);
        sdtrack_step(s, yr, (const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])rr, ur);
        for (j = 0; j < N_U; j++) {
            UN[j][0] = u[j] = (double)ur[j] * sil_lsb[j];
            cx->u[k * N_U + j] = (double)ur[j];
        }
        for (j = 0; j < N_Y; j++) cx->y[k * N_Y + j] = (double)yr[j];
        for (i = 0; i < 2; i++)
            for (j = 0; j < SDTRACK_NDER; j++)
                for (m = 0; m < SDTRACK_NZ; m++)
                    r[(i * SDTRACK_NDER + j) * SDTRACK_NZ + m] = (double)rr[i][j][m];
        cx->run[k] = ran;
    }
#else
    sdtrack_step_f64(s, y, (const double (*)[SDTRACK_NDER][SDTRACK_NZ])ref, u);
    for (j = 0; j < N_U; j++) UN[j][0] = u[j];
    (void)cx; (void)k; (void)ran;
#endif
#endif
    (void)TI;
}

static void UNIT(law_init)(const double Y[N_Y][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const double TI[N_TM][W], law_state *SN, double UN[N_U][W],
                           const void *ctx, const int64_t b[W], int64_t k)
{
#ifndef SDTRACK_H /* (sdtrack_start starts the predictive law) */
    sdtrack_init(&SN->s[0]); /* the deliverable's constants are in its code, not in P */
#endif
    sil_call(&SN->s[0], Y, RK, RK1, TI, UN, (const sil_context *)ctx, k, 1);
    (void)P; (void)b;
}

static void UNIT(law_step)(const double Y[N_Y][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const law_state *S, const double TI[N_TM][W], law_state *SN,
                           double UN[N_U][W], const void *ctx, const int64_t b[W], int64_t k)
{
    if (S != SN) SN->s[0] = S->s[0];
    sil_call(&SN->s[0], Y, RK, RK1, TI, UN, (const sil_context *)ctx, k, TI[TM_RUN][0] > 0.5);
    (void)P; (void)b;
}

static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)
{
    if (ran[0]) S->s[0] = SN->s[0];
}

/* The fixed-point deliverable's overflow counters into the loop's counts, and zero: a
 * discarded step's saturations count, as the simulation counts them. */
static void UNIT(law_counts)(law_state *SN, int64_t *counts, const int64_t b[W], int nl)
{
#if SDTRACK_FIXED_POINT
    int i;
    for (i = 0; i < SDTRACK_NSIGNALS && nl > 0; i++) {
        counts[b[0] * SDTRACK_NSIGNALS + i] += (int64_t)SN->s[0].overflows[i];
        SN->s[0].overflows[i] = 0u;
    }
#else
    (void)SN; (void)counts; (void)b; (void)nl;
#endif
}
