/* Timing harness of benchmarks/bench_codegen.py: runs the generated step over the recorded
 * samples of one closed loop, REPEATS times (the law restarted each time), and prints the
 * median ns per step over ROUNDS rounds. bench_data.h holds PIL_STEPS, pil_y, pil_ref. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "sdtrack_law.h"
#include "bench_data.h"

#define ROUNDS 15

static int compare(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    const long repeats = argc > 1 ? atol(argv[1]) : 200;
    double ns[ROUNDS];
    volatile double sink = 0.0;
    int r, k;
    long i;
    for (r = 0; r < ROUNDS; r++) {
        struct timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (i = 0; i < repeats; i++) {
            sdtrack_state s;
            BENCH_OUT u[SDTRACK_NU];
            sdtrack_init(&s);
            for (k = 0; k < PIL_STEPS; k++) {
                BENCH_STEP(&s, pil_y[k], pil_ref[k], u);
                sink += (double)u[0];
            }
        }
        clock_gettime(CLOCK_MONOTONIC, &t1);
        ns[r] = ((double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec))
                / ((double)repeats * PIL_STEPS);
    }
    qsort(ns, ROUNDS, sizeof ns[0], compare);
    printf("%.3f %g\n", ns[ROUNDS / 2], (double)sink);
    return 0;
}
