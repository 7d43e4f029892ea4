/* The constants and helpers of the one loop (engine/c/loop.c), included once by every C
 * engine kernel before its blocks. */
#ifndef SDTRACK_LOOP_H
#define SDTRACK_LOOP_H
#include <math.h>
#include <stdint.h>
#include <string.h>

/* The metrics-only accumulators (the twins of array_math.track_state and track_input): acc
 * = (sum of e^2, max e in the steady window, last e, min speed, diverged, max |u_j|...). */
static void track_state(double *acc, double x1, double x2, double speed, const double *z,
                        int64_t k, int64_t steady_k)
{
    const double dx = x1 - z[2 * k], dy = x2 - z[2 * k + 1];
    double e = sqrt(dx * dx + dy * dy);
    if (isnan(e) || isinf(e)) {
        e = INFINITY;
        acc[4] = 1.0;
    }
    acc[0] += e * e;
    if (k >= steady_k && e > acc[1]) {
        acc[1] = e;
    }
    acc[2] = e;
    if (isnan(speed) || isinf(speed)) {
        speed = -INFINITY;
        acc[4] = 1.0;
    }
    if (speed < acc[3]) {
        acc[3] = speed;
    }
}

static void track_input(double *acc, int j, double u)
{
    double a = fabs(u);
    if (isnan(a)) {
        a = INFINITY;
    }
    if (a > acc[5 + j]) {
        acc[5 + j] = a;
    }
}

#define N_TM 11 /* the columns of the timing table, sdtrack.run.timing.COLUMNS */
#define TM_FRESH 2
#define TM_OFFSET 3
#define TM_D1 4
#define TM_D2 5
#define TM_RUN 6
#define TM_PRE 7
#define TM_APPLY 8
#define TM_GRID 10
#ifndef N_REF /* a law that reads a reference preview defines more columns before */
#define N_REF 8 /* z_d, z_d', z_d'', z_d''' of two components */
#endif
#endif
