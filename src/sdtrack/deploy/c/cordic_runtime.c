/* ---- CORDIC (the C twins of sdtrack.fixed.intops.sincos and atan2) ---------------------
 * Angles carry SD_ANGLE_FRAC fractional bits, sine and cosine SD_TRIG_FRAC; SD_CORDIC_N
 * rotations with the arctangents SD_ATAN and the gain compensation SD_CORDIC_GAIN_INV.
 * SDTRACK_UNROLL (see fixed_runtime.c) selects the branch-free, unrolled rotations; the
 * default is the compact loop a board wants (fewer instructions on a Cortex-M4, whose
 * conditional execution makes the branches cheap). Both give the same bits. */

/* (cos a, sin a) of a * 2^s: wrapped into (-pi, pi], reflected into [-pi/2, pi/2]. After the
 * wrap every value fits 32 bits: |z| <= pi 2^29, and the rotated vector's length never
 * exceeds its final 2^SD_TRIG_FRAC, so x, y, x -+ y 2^-i stay below 2^31. */
static inline void sd_sincos(int64_t a, int s, int64_t *cos_out, int64_t *sin_out)
{
    int32_t z = (int32_t)sd_wrap_angle(sd_shl(a, s), SD_PI_A, SD_TWO_PI_A);
    const int flip = z > SD_HALF_PI_A || z < -SD_HALF_PI_A;
    int32_t x = (int32_t)SD_CORDIC_GAIN_INV;
    int32_t y = 0;
    int i;
    if (z > SD_HALF_PI_A) {
        z = (int32_t)(z - SD_PI_A);
    } else if (z < -SD_HALF_PI_A) {
        z = (int32_t)(z + SD_PI_A);
    }
#if defined(SDTRACK_UNROLL)
    SD_UNROLL
    for (i = 0; i < SD_CORDIC_N; i++) {
        /* d = +1 for z >= 0, -1 else, applied as (v ^ m) - m with m = 0 or -1: no branch
         * for a host's predictor to miss */
        const uint32_t m = 0u - (uint32_t)(z < 0);
        const uint32_t xs = (uint32_t)sd_asr32(x, i);
        const uint32_t ys = (uint32_t)sd_asr32(y, i);
        x = (int32_t)((uint32_t)x - ((ys ^ m) - m));
        y = (int32_t)((uint32_t)y + ((xs ^ m) - m));
        z = (int32_t)((uint32_t)z - (((uint32_t)SD_ATAN[i] ^ m) - m));
    }
#else
    for (i = 0; i < SD_CORDIC_N; i++) {
        const int32_t xs = sd_asr32(x, i);
        const int32_t ys = sd_asr32(y, i);
        if (z >= 0) {
            x -= ys;
            y += xs;
            z -= SD_ATAN[i];
        } else {
            x += ys;
            y -= xs;
            z += SD_ATAN[i];
        }
    }
#endif
    *cos_out = flip ? -(int64_t)x : (int64_t)x;
    *sin_out = flip ? -(int64_t)y : (int64_t)y;
}

/* atan2(y 2^sy, x 2^sx) in (-pi, pi] by vectoring; atan2(0, 0) = 0. */
static inline int64_t sd_atan2(int64_t y, int64_t x, int sy, int sx)
{
    int64_t z = 0;
    int i;
    y = sd_shl(y, sy);
    x = sd_shl(x, sx);
    if (x == 0 && y == 0) {
        return 0;
    }
    if (x < 0) {
        z = y >= 0 ? SD_PI_A : -SD_PI_A;
        x = -x;
        y = -y;
    }
#if defined(SDTRACK_UNROLL)
    SD_UNROLL
    for (i = 0; i < SD_CORDIC_N; i++) {
        /* rotate towards y = 0 (d = -1 for y < 0), branch-free as in sd_sincos */
        const uint64_t m = 0u - (uint64_t)(y < 0);
        const uint64_t xs = (uint64_t)sd_asr(x, i);
        const uint64_t ys = (uint64_t)sd_asr(y, i);
        x = (int64_t)((uint64_t)x + ((ys ^ m) - m));
        y = (int64_t)((uint64_t)y - ((xs ^ m) - m));
        z = (int64_t)((uint64_t)z + (((uint64_t)SD_ATAN[i] ^ m) - m));
    }
#else
    for (i = 0; i < SD_CORDIC_N; i++) {
        const int64_t xs = sd_asr(x, i);
        const int64_t ys = sd_asr(y, i);
        if (y < 0) {
            x -= ys;
            y += xs;
            z -= SD_ATAN[i];
        } else {
            x += ys;
            y -= xs;
            z += SD_ATAN[i];
        }
    }
#endif
    return z;
}
