/* SIL of the predictive law: its plant, the unicycle's exact ZOH step (25) in double by the
 * solver's own zoh_state, as the simulation's loop holds it (engine/c/predictive.c), with
 * the series coefficients of sdtrack.engine.zoh_series. */
#include "predictive_solver.c"

void sil_plant_step(const double *coefficients, double x[4], double a, double w, double tau);

void sil_plant_step(const double *coefficients, double x[4], double a, double w, double tau)
{
    series c;
    c.sinc = coefficients;
    c.g = coefficients + N_SERIES;
    c.h = coefficients + 2 * N_SERIES;
    zoh_state(&c, x, a, w, tau, x);
}
