/* The C integer primitives of generated laws, exported for tests/test_codegen.py, which
 * compares them with sdtrack.fixed.intops on random values. The runtime files are
 * concatenated in front of this one by the test. */
int64_t t_round_shift(int64_t v, int s, int mode);
int64_t t_cast(int64_t v, int s, int mode, int word, int sgn, int omode, uint32_t *count);
int64_t t_div_cast(int64_t a, int64_t b, int sn, int sd, int mode, int word, int sgn,
                   int omode, uint32_t *count);
int64_t t_sqrt_cast(int64_t a, int s, int up, int nbits, int mode, int word, int sgn,
                    int omode, uint32_t *count);
int64_t t_wrap(int64_t a, int64_t pi_raw, int64_t two_pi_raw);
void t_sincos(int64_t a, int s, int64_t *c, int64_t *sn);
int64_t t_atan2(int64_t y, int64_t x, int sy, int sx);
int64_t t_quantize(double v, double scale, int mode, int word, int sgn, int omode,
                   double limit, uint32_t *count);

int64_t t_round_shift(int64_t v, int s, int mode)
{
    return sd_round_shift(v, s, mode);
}

int64_t t_cast(int64_t v, int s, int mode, int word, int sgn, int omode, uint32_t *count)
{
    return sd_cast(v, s, mode, word, sgn, omode, count);
}

int64_t t_div_cast(int64_t a, int64_t b, int sn, int sd, int mode, int word, int sgn,
                   int omode, uint32_t *count)
{
    return sd_div_cast(a, b, sn, sd, mode, word, sgn, omode, count);
}

int64_t t_sqrt_cast(int64_t a, int s, int up, int nbits, int mode, int word, int sgn,
                    int omode, uint32_t *count)
{
    return sd_sqrt_cast(a, s, up, nbits, mode, word, sgn, omode, count);
}

int64_t t_wrap(int64_t a, int64_t pi_raw, int64_t two_pi_raw)
{
    return sd_wrap_angle(a, pi_raw, two_pi_raw);
}

void t_sincos(int64_t a, int s, int64_t *c, int64_t *sn)
{
    sd_sincos(a, s, c, sn);
}

int64_t t_atan2(int64_t y, int64_t x, int sy, int sx)
{
    return sd_atan2(y, x, sy, sx);
}

int64_t t_quantize(double v, double scale, int mode, int word, int sgn, int omode,
                   double limit, uint32_t *count)
{
    return sd_quantize(v, scale, mode, word, sgn, omode, limit, count);
}
