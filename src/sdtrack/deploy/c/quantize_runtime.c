/* ---- the ADC and the reference quantizer (sdtrack.fixed.intops.adc, float_to_raw) -----
 * Real value -> raw: value * 2^frac (exact), rounded by the type's mode, clipped to
 * +-limit, then saturated or wrapped into the type; NaN reads 0 and counts as an overflow.
 * Written without <math.h>: floor is exact on doubles through a 64-bit conversion. */

static inline double sd_floor(double x)
{
    double t;
    if (!(x > -4503599627370496.0 && x < 4503599627370496.0)) {
        return x; /* |x| >= 2^52: already an integer (or inf) */
    }
    t = (double)(int64_t)x;
    return t > x ? t - 1.0 : t;
}

static inline double sd_rint(double x) /* ties to even */
{
    double f, d;
    if (!(x > -4503599627370496.0 && x < 4503599627370496.0)) {
        return x;
    }
    f = sd_floor(x);
    d = x - f;
    if (d > 0.5 || (d == 0.5 && ((int64_t)f & 1) != 0)) {
        return f + 1.0;
    }
    return f;
}

static inline int64_t sd_quantize(double value, double scale, int mode, int word, int is_signed,
                           int omode, double limit, uint32_t *count)
{
    double x = value * scale;
    double r;
    uint32_t hit = 0;
    int64_t out;
    const int nan = x != x;
    if (nan) {
        x = 0.0;
    }
    switch (mode) {
    case SD_FLOOR:
        r = sd_floor(x);
        break;
    case SD_CEILING:
        r = -sd_floor(-x);
        break;
    case SD_ZERO:
        r = x < 0.0 ? -sd_floor(-x) : sd_floor(x);
        break;
    case SD_NEAREST:
        r = sd_floor(x + 0.5);
        break;
    case SD_ROUND:
        r = x < 0.0 ? -sd_floor(-x + 0.5) : sd_floor(x + 0.5);
        break;
    default:
        r = sd_rint(x);
        break;
    }
    r = r > limit ? limit : (r < -limit ? -limit : r);
    out = sd_overflow((int64_t)r, word, is_signed, omode, &hit);
    if (hit != 0u || nan) {
        *count += 1u;
    }
    return out;
}
