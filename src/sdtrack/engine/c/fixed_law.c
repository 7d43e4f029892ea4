/* The C engine's fixed-point law: the generated integer-only law of sdtrack.deploy
 * (sdtrack_law.c, its parameters read at run time from the law's state) as the state
 * machine of the one loop, engine/c/loop.c, one sdtrack_state per lane: the ADC, the board's
 * timestamps and the deliverable's own sdtrack_step, as a board runs it, each output back in
 * input units at its LSB. The including file (sdtrack.engine.c_fixed.fixed_kernel_source)
 * includes sdtrack_law.c and defines, besides loop.c's sizes,
 *
 *   FIXED_N_PAR          the law's runtime parameters, read from P into s->par at k = 0
 *   fixed_lsb[N_U]       each output's LSB
 *   FIXED_TI_COLUMNS     with SDTRACK_NTI: the timing table's column of each timestamp
 *   fixed_adc(s, y, yr)  the ADC: yr[j] = y[j] in its measurement type, each overflow
 *                        counted where the simulation counts it
 */

#define LAW_IN_PLACE
typedef struct {
    sdtrack_state s[W];
} law_state;

/* One lane's step on s, as the deliverable runs it on a board. */
static void UNIT(fixed_call)(sdtrack_state *s, int l, const double Y[N_Y][W],
                             const REF_T RK[N_REF][W], const REF_T RK1[N_REF][W],
                             const double TI[N_TM][W], double UN[N_U][W])
{
    double y[N_Y];
    sdtrack_raw yr[N_Y], rr2[2][SDTRACK_NDER][SDTRACK_NZ], ur[N_U];
    int j, m;
    for (j = 0; j < N_Y; j++) y[j] = Y[j][l];
    fixed_adc(s, y, yr);
    for (j = 0; j < SDTRACK_NDER; j++)
        for (m = 0; m < SDTRACK_NZ; m++) {
            rr2[0][j][m] = (sdtrack_raw)RK[j * 2 + m][l];
            rr2[1][j][m] = (sdtrack_raw)RK1[j * 2 + m][l];
        }
#ifdef SDTRACK_NTI
    {
        static const int col[SDTRACK_NTI] = FIXED_TI_COLUMNS;
        double ti[SDTRACK_NTI];
        for (j = 0; j < SDTRACK_NTI; j++) ti[j] = TI[col[j]][l];
        sdtrack_set_timestamps(s, ti);
    }
#endif
    sdtrack_step(s, yr, (const sdtrack_raw (*)[SDTRACK_NDER][SDTRACK_NZ])rr2, ur);
    for (j = 0; j < N_U; j++) UN[j][l] = (double)ur[j] * fixed_lsb[j];
    (void)TI;
}

static void UNIT(law_init)(const double Y[N_Y][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const double TI[N_TM][W], law_state *SN, double UN[N_U][W],
                           const void *ctx, const int64_t b[W], int64_t k)
{
    int l, jp;
    for (l = 0; l < W; l++) {
        sdtrack_state *s = &SN->s[l];
        sdtrack_init(s);
        for (jp = 0; jp < FIXED_N_PAR; jp++) s->par[jp] = (sdtrack_raw)P[jp][l];
        UNIT(fixed_call)(s, l, Y, RK, RK1, TI, UN);
    }
    (void)ctx; (void)b; (void)k;
}

static void UNIT(law_step)(const double Y[N_Y][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const law_state *S, const double TI[N_TM][W], law_state *SN,
                           double UN[N_U][W], const void *ctx, const int64_t b[W], int64_t k)
{
    int l;
    for (l = 0; l < W; l++) {
        sdtrack_state *s = &SN->s[l];
        if (S != SN) *s = S->s[l];
        UNIT(fixed_call)(s, l, Y, RK, RK1, TI, UN);
    }
    (void)P; (void)ctx; (void)b; (void)k;
}

static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)
{
    int l;
    for (l = 0; l < W; l++)
        if (ran[l]) S->s[l] = SN->s[l];
}

/* The overflows the last call counted, into the loops' counters (discarded runs included,
 * as the reference loop counts them), and zero in SN. */
static void UNIT(law_counts)(law_state *SN, int64_t *counts, const int64_t b[W], int nl)
{
    int l, i;
    for (l = 0; l < nl; l++)
        for (i = 0; i < SDTRACK_NSIGNALS; i++) {
            counts[b[l] * SDTRACK_NSIGNALS + i] += (int64_t)SN->s[l].overflows[i];
            SN->s[l].overflows[i] = 0u;
        }
}
