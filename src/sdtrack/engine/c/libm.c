/* The C library's scalar sin, cos and atan2 over arrays, for the numpy reference engine
 * (sdtrack.engine.array_math): the functions the compiled kernels call, so the reference
 * engine gives their bits (numpy's own may be SIMD variants that differ in the last ulp).
 * Built without fast-math, so the compiler neither vectorizes nor replaces the calls. */
#include <math.h>
#include <stdint.h>

void sdtrack_sin(int64_t n, const double *a, double *out)
{
    int64_t i;
    for (i = 0; i < n; i++) {
        out[i] = sin(a[i]);
    }
}

void sdtrack_cos(int64_t n, const double *a, double *out)
{
    int64_t i;
    for (i = 0; i < n; i++) {
        out[i] = cos(a[i]);
    }
}

void sdtrack_atan2(int64_t n, const double *y, const double *x, double *out)
{
    int64_t i;
    for (i = 0; i < n; i++) {
        out[i] = atan2(y[i], x[i]);
    }
}
