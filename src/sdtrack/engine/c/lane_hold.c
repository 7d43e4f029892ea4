/* The plant of the one loop (engine/c/loop.c) over the lanes of a block by a scalar hold:
 * UNIT(hold_par), UNIT(hold_load) and UNIT(hold) on the function
 *
 *   static void hold(double x[N_X], const double u[N_U], double tau, const double *hp)
 *
 * that the including file defines before it (sdtrack.engine.c_fixed.scalar_hold: a plant's
 * or a truth's traced hold step, x updated in place, hp the values of its parameters). Each
 * lane reads its own row of hp (hs values per loop; hs = 0: one row shared by all). Used by
 * the fixed-point loop, SIL's loop and the predictive law's loop on a truth. */

typedef struct {
    const double *row[W]; /* each lane's row of hp */
} UNIT(hold_par);

static void UNIT(hold_load)(const double *hp, int64_t hs, const int64_t b[W],
                            UNIT(hold_par) *H)
{
    int l;
    for (l = 0; l < W; l++) H->row[l] = hp + b[l] * hs;
}

static void UNIT(hold)(double X[N_X][W], const double UA[N_U][W], const double TAU[W],
                       const UNIT(hold_par) *H)
{
    double x[N_X], u[N_U];
    int l, j;
    for (l = 0; l < W; l++) {
        for (j = 0; j < N_X; j++) x[j] = X[j][l];
        for (j = 0; j < N_U; j++) u[j] = UA[j][l];
        hold(x, u, TAU[l], H->row[l]);
        for (j = 0; j < N_X; j++) X[j][l] = x[j];
    }
}
