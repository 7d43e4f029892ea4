/* The predictive law one step at a time: the law of engine/c/predictive.c (its plan_start
 * and plan_step as the loop's law_init and law_step, unchanged: this file includes it) for
 * one loop, for a caller that owns the loop (the ROS 2 controller node). No part of the law
 * is written here: each function fills the lane arrays the loop of loop.c would and calls
 * the law's own step. */
#include "predictive.c"

/* The law's state (its work arrays, last sample, last output, plan) for one loop. */
int64_t sdtrack_pstep_state_size(void)
{
    return (int64_t)sizeof(law_state);
}

static void lanes(const double *y, const double *par, const double *ti, double Y[N_X][W],
                  double P[N_P][W], double TI[N_TM][W])
{
    int j;
    for (j = 0; j < N_X; j++) Y[j][0] = y[j];
    for (j = 0; j < N_P; j++) P[j][0] = par[j];
    for (j = 0; j < N_TM; j++) TI[j][0] = ti[j];
}

/* Step k of the law on the sample y (4), its parameters par (N_P: L1, L2, V_min, phi21,
 * phi22 and the actuator's two limits) and the step's timing row ti (N_TM); k = 0 starts
 * the law (law_init). u (2) receives U_k before saturation; returns the subproblems that
 * stopped at the pass limit in this step, or -1 when the law could not allocate its work. */
int64_t sdtrack_pstep(law_state *S, const double *y, const double *par, const double *ti,
                      const void *ctx, int64_t k, double *u)
{
    double Y[N_X][W], P[N_P][W], TI[N_TM][W], UN[N_U][W];
    REF_T RK[N_REF][W];
    const int64_t b[W] = {0};
    int64_t capped;
    memset(RK, 0, sizeof RK); /* the law reads its preview from ctx, not these rows */
    lanes(y, par, ti, Y, P, TI);
    if (k == 0) {
        UNIT(law_init)(Y, RK, RK, P, TI, S, UN, ctx, b, 0);
    } else {
        UNIT(law_step)(Y, RK, RK, P, S, TI, S, UN, ctx, b, k);
    }
    u[0] = UN[0][0];
    u[1] = UN[1][0];
    if (S->s[0].failed) return -1;
    capped = S->s[0].capped;
    S->s[0].capped = 0;
    return capped;
}

/* The law's work arrays freed (after its last step). */
void sdtrack_pstep_free(law_state *S)
{
    UNIT(law_finish)(S, 1);
}
