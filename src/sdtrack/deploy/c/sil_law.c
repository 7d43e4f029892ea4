/* SIL: the deliverable sdtrack_law.c (compiled as it is shipped, linked beside this file) as
 * the law of the one loop, engine/c/loop.c: a state machine on W = 1 lane of sdtrack_state,
 * driven through the deliverable's own API (sdtrack_init, sdtrack_set_timestamps, and
 * sdtrack_step_f64; in fixed point its two halves sdtrack_quantize and sdtrack_step, so that
 * the raw values a board receives and sends are seen).
 *
 * The including file defines, besides loop.c's sizes and W = 1: SIL_TI_COLUMNS (the timing
 * table's column of each timestamp, with the header's SDTRACK_NTI) and, in fixed point,
 * sil_lsb[N_U] (the real value of one LSB of each output). ctx is a sil_record or NULL: per
 * step k, what the law read and wrote (raw in fixed point; what PIL sends the board and
 * expects back) and whether the loop kept the step. */
#if W != 1
#error "the deliverable runs one loop at a time: W must be 1"
#endif

typedef struct {
    double *y;   /* (N, N_X) the samples the law read (after the ADC in fixed point) */
    double *ref; /* (N, 2, SDTRACK_NDER, SDTRACK_NZ) the reference samples it read */
    double *ti;  /* (N, SDTRACK_NTI) its timestamps (raw in fixed point), if it reads any */
    double *u;   /* (N, N_U) its outputs, before the saturation (raw in fixed point) */
    double *run; /* (N) 1 where the loop kept the step's state and output, 0 discarded */
} sil_record;

#define LAW_IN_PLACE
typedef struct {
    sdtrack_state s[W];
} law_state;

/* One call of the deliverable on the loop's sample Y, reference rows RK, RK1 and timing row
 * TI; U_k into UN, recorded as step k (kept: ran) if rec. */
static void sil_call(sdtrack_state *s, const double Y[N_X][W], const REF_T RK[N_REF][W],
                     const REF_T RK1[N_REF][W], const double TI[N_TM][W], double UN[N_U][W],
                     const sil_record *rec, int64_t k, int ran)
{
    double y[N_X], ref[2][SDTRACK_NDER][SDTRACK_NZ], u[N_U];
    int i, j, m;
    for (j = 0; j < N_X; j++) y[j] = Y[j][0];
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
        if (rec)
            for (j = 0; j < SDTRACK_NTI; j++) rec->ti[k * SDTRACK_NTI + j] = (double)s->ti[j];
    }
#endif
#if SDTRACK_FIXED_POINT
    {
        sdtrack_raw yr[N_X], rr[2][SDTRACK_NDER][SDTRACK_NZ], ur[N_U];
        sdtrack_quantize(s, y, (const double (*)[SDTRACK_NDER][SDTRACK_NZ])ref, yr, rr);
        sdtrack_step(s, yr, (const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])rr, ur);
        for (j = 0; j < N_U; j++) u[j] = (double)ur[j] * sil_lsb[j];
        if (rec) {
            for (j = 0; j < N_X; j++) y[j] = (double)yr[j];
            for (i = 0; i < 2; i++)
                for (j = 0; j < SDTRACK_NDER; j++)
                    for (m = 0; m < SDTRACK_NZ; m++) ref[i][j][m] = (double)rr[i][j][m];
        }
        if (rec)
            for (j = 0; j < N_U; j++) rec->u[k * N_U + j] = (double)ur[j];
    }
#else
    sdtrack_step_f64(s, y, (const double (*)[SDTRACK_NDER][SDTRACK_NZ])ref, u);
    if (rec)
        for (j = 0; j < N_U; j++) rec->u[k * N_U + j] = u[j];
#endif
    for (j = 0; j < N_U; j++) UN[j][0] = u[j];
    if (rec) {
        for (j = 0; j < N_X; j++) rec->y[k * N_X + j] = y[j];
        for (i = 0; i < 2; i++)
            for (j = 0; j < SDTRACK_NDER; j++)
                for (m = 0; m < SDTRACK_NZ; m++)
                    rec->ref[((k * 2 + i) * SDTRACK_NDER + j) * SDTRACK_NZ + m] = ref[i][j][m];
        rec->run[k] = ran;
    }
    (void)TI;
}

static void UNIT(law_init)(const double Y[N_X][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const double TI[N_TM][W], law_state *SN, double UN[N_U][W],
                           const void *ctx, const int64_t b[W], int64_t k)
{
    sdtrack_init(&SN->s[0]); /* the deliverable's constants are in its code, not in P */
    sil_call(&SN->s[0], Y, RK, RK1, TI, UN, (const sil_record *)ctx, k, 1);
    (void)P; (void)b;
}

static void UNIT(law_step)(const double Y[N_X][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const law_state *S, const double TI[N_TM][W], law_state *SN,
                           double UN[N_U][W], const void *ctx, const int64_t b[W], int64_t k)
{
    if (S != SN) SN->s[0] = S->s[0];
    sil_call(&SN->s[0], Y, RK, RK1, TI, UN, (const sil_record *)ctx, k, TI[TM_RUN][0] > 0.5);
    (void)P; (void)b;
}

static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)
{
    if (ran[0]) S->s[0] = SN->s[0];
}

/* The deliverable's overflow counters (fixed point) into the loop's counts, and zero: a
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
