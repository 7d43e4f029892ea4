/* SIL of the predictive law: the deliverable sdtrack_law.c (compiled as it is shipped,
 * linked beside this file) as the law of the one loop, engine/c/loop.c, on one lane: the
 * sampler, the saturation, the hold and every timing rule are the loop's, as for every law.
 * The plant is the simulation's: the unicycle's exact ZOH step in double (sil_plant.c, its
 * own translation unit, since the law's header may make the law's types float).
 *
 * ctx is a sil_preview: the reference preview of the whole run in the law's real type, from
 * which each step takes its window (the positions from t_k, the velocities from t_k). */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "sdtrack_law.h"
#include "loop.h"

typedef struct {
    const sdtrack_real *zref; /* z_d(j T / M), j = 0 ... (N + H) M, as (x, y) pairs */
    const sdtrack_real *zvel; /* z_d'(i T), i = 0 ... N + H, as (x, y) pairs */
    const sdtrack_real *ref0; /* z_d(0), z_d'(0), z_d'(T) */
} sil_preview;

/* the unicycle's exact ZOH step (25) over tau, in place (sil_plant.c) */
void sil_plant_step(const double *coefficients, double x[4], double a, double w, double tau);

#define N_X SDTRACK_NX
#define N_U SDTRACK_NU
#define N_P 1 /* the deliverable's constants are in its code */
#define SPEED 2
#define POS_X 0
#define POS_Y 1
#define REF_T double
#define PAR_T double
#define W 1
#define UNIT(name) name##_1
#define LAW_IN_PLACE
typedef struct {
    sdtrack_state s[W];
} law_state;

static void sil_sample(const double Y[N_X][W], sdtrack_real y[SDTRACK_NX])
{
    int j;
    for (j = 0; j < SDTRACK_NX; j++) y[j] = (sdtrack_real)Y[j][0];
}

/* k = 0: sdtrack_start on the first sample. */
static void UNIT(law_init)(const double Y[N_X][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const double TI[N_TM][W], law_state *SN, double UN[N_U][W],
                           const void *ctx, const int64_t b[W], int64_t k)
{
    const sil_preview *cx = (const sil_preview *)ctx;
    sdtrack_real y[SDTRACK_NX], u[SDTRACK_NU];
    int j;
    sil_sample(Y, y);
    sdtrack_start(&SN->s[0], y, cx->ref0, cx->zref, cx->zvel, u);
    for (j = 0; j < N_U; j++) UN[j][0] = (double)u[j];
    (void)RK; (void)RK1; (void)P; (void)TI; (void)b; (void)k;
}

/* k >= 1: sdtrack_step on the sample and the preview from t_k; a step the board does not
 * run leaves the law as it is, and its last output stands. */
static void UNIT(law_step)(const double Y[N_X][W], const REF_T RK[N_REF][W],
                           const REF_T RK1[N_REF][W], const PAR_T P[N_P][W],
                           const law_state *S, const double TI[N_TM][W], law_state *SN,
                           double UN[N_U][W], const void *ctx, const int64_t b[W], int64_t k)
{
    const sil_preview *cx = (const sil_preview *)ctx;
    sdtrack_real y[SDTRACK_NX], u[SDTRACK_NU];
    int j;
    if (S != SN) SN->s[0] = S->s[0];
    if (TI[TM_RUN][0] > 0.5) {
        sil_sample(Y, y);
        sdtrack_step(&SN->s[0], y, cx->zref + 2 * k * SDTRACK_M, cx->zvel + 2 * k, u);
    }
    for (j = 0; j < N_U; j++) UN[j][0] = (double)SN->s[0].out[j];
    (void)RK; (void)RK1; (void)P; (void)b;
}

static void UNIT(law_keep)(const int ran[W], const law_state *SN, law_state *S)
{
    if (ran[0]) S->s[0] = SN->s[0];
}

static void UNIT(law_counts)(law_state *SN, int64_t *counts, const int64_t b[W], int nl)
{
    (void)SN; (void)counts; (void)b; (void)nl; /* the state keeps its capped count */
}

/* The plant: the series coefficients of the ZOH step in hp. */
static void UNIT(hold)(double X[N_X][W], const double UA[N_U][W], const double TAU[W],
                       const double *hp)
{
    double x[N_X];
    int j;
    for (j = 0; j < N_X; j++) x[j] = X[j][0];
    sil_plant_step(hp, x, UA[0][0], UA[1][0], TAU[0]);
    for (j = 0; j < N_X; j++) X[j][0] = x[j];
}

#include "loop.c"
#define KERNEL_FULL kernel_block_1
#define KERNEL_FULL_W 1
#include "loop_export.c"
