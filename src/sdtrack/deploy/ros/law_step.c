/* A traced law one step at a time, in C: the C engine's own kernel of the law's program
 * (kernel.c, written by sdtrack.engine.c_lanes.kernel_source: the law and hold in lane form
 * and the one loop of loop.c) included unchanged, and its one-lane law_init / law_step and
 * the loop's saturation called for one loop, for a caller that owns the loop (the ROS 2
 * controller node). Nothing of the law is written here. */
#include "kernel.c"

/* The law's state for one loop. */
int64_t sdtrack_law_state_size(void)
{
    return (int64_t)sizeof(law_state_1);
}

/* Step k of the law (k = 0: law_init) on the sample y (N_X), the reference rows at t_k and
 * t_{k+1} (N_REF each: z_d, z_d', z_d'', z_d''' by component, then a law's preview), the
 * parameters par (N_P) and the timing row ti (N_TM); u (N_U) receives the input clipped to
 * lim (N_U), as the loop writes it, and counts (the loop's row: signals, then the status
 * counters) the step's counts. */
void sdtrack_law_step(law_state_1 *S, const double *y, const double *rk, const double *rk1,
                      const double *par, const double *ti, const double *lim, int64_t k,
                      double *u, int64_t *counts)
{
    double Y[N_X][1], RK[N_REF][1], RK1[N_REF][1], P[N_P][1], TI[N_TM][1], UN[N_U][1];
    const int64_t b[1] = {0};
    law_state_1 SN;
    int j;
    for (j = 0; j < N_X; j++) Y[j][0] = y[j];
    for (j = 0; j < N_REF; j++) {
        RK[j][0] = rk[j];
        RK1[j][0] = rk1[j];
    }
    for (j = 0; j < N_P; j++) P[j][0] = par[j];
    for (j = 0; j < N_TM; j++) TI[j][0] = ti[j];
    if (k == 0) {
        law_init_1(Y, RK, RK1, P, TI, S, UN, NULL, b, 0);
    } else {
        law_step_1(Y, RK, RK1, P, S, TI, &SN, UN, NULL, b, k);
        *S = SN;
    }
    law_counts_1(S, counts, b, 1);
    for (j = 0; j < N_U; j++) u[j] = clip_1(UN[j][0], lim[j]);
}
