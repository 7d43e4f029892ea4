/* ---- integer primitives (the C twins of sdtrack.fixed.intops) -------------------------
 * Every value is a raw int64_t; a type-dependent number (shift, word length, mode) is an
 * argument, a constant at every call site. Sums, products and left shifts wrap modulo 2^64
 * as the simulation's int64 does (computed on uint64_t: no signed overflow, no undefined
 * behaviour); right shifts are floor shifts whatever the compiler's signed >>. */

#define SD_FLOOR 0
#define SD_CEILING 1
#define SD_ZERO 2
#define SD_NEAREST 3
#define SD_ROUND 4
#define SD_CONVERGENT 5
#define SD_SATURATE 0
#define SD_WRAP 1

/* Compiled with SDTRACK_UNROLL (the host C engine is), the CORDIC rotations and the square
 * root's digits are branch-free and unrolled by GCC: constant shifts, no loop counter, no
 * branch for a host's predictor to miss (about 25 % off a 16-bit SD step on x86-64). The
 * default is the compact, branchy loop a board wants (less flash and stack, fewer
 * instructions on a Cortex-M4). Both give the same bits (tests: the C engine and SIL/PIL
 * against the simulation). */
#if defined(SDTRACK_UNROLL) && defined(__GNUC__) && !defined(__clang__)
#define SD_UNROLL _Pragma("GCC unroll 64")
#else
#define SD_UNROLL
#endif

static inline int64_t sd_lsl(int64_t v, int s)  /* v * 2^s, modulo 2^64 (0 from s = 64) */
{
    return s > 63 ? 0 : (int64_t)((uint64_t)v << s);
}

static inline int64_t sd_asr(int64_t v, int s)  /* floor(v / 2^s) */
{
    if (s > 63) {
        s = 63;
    }
    return v >= 0 ? (int64_t)((uint64_t)v >> s) : (int64_t)~(~(uint64_t)v >> s);
}

static inline int64_t sd_shl(int64_t v, int s)  /* v * 2^s for any sign of s */
{
    return s >= 0 ? sd_lsl(v, s) : sd_asr(v, -s);
}

static inline int64_t sd_add(int64_t a, int64_t b)
{
    return (int64_t)((uint64_t)a + (uint64_t)b);
}

static inline int64_t sd_sub(int64_t a, int64_t b)
{
    return (int64_t)((uint64_t)a - (uint64_t)b);
}

static inline int64_t sd_mul(int64_t a, int64_t b)
{
    return (int64_t)((uint64_t)a * (uint64_t)b);
}

static inline int64_t sd_neg(int64_t a)
{
    return (int64_t)(0u - (uint64_t)a);
}

/* floor(num / den) for den > 0, by restoring division: no call into the compiler's 64-bit
 * division routine, which a 32-bit core would link (about 1 KiB of flash). */
/* 32-bit twins, used where the propagated type of the result fits 32 bits (then every
 * operand does too and the int64 result would be the same number). */
static inline int32_t sd_lsl32(int32_t v, int s)
{
    return s > 31 ? 0 : (int32_t)((uint32_t)v << s);
}

static inline int32_t sd_asr32(int32_t v, int s)
{
    if (s > 31) {
        s = 31;
    }
    return v >= 0 ? (int32_t)((uint32_t)v >> s) : (int32_t)~(~(uint32_t)v >> s);
}

static inline int32_t sd_add32(int32_t a, int32_t b)
{
    return (int32_t)((uint32_t)a + (uint32_t)b);
}

static inline int32_t sd_sub32(int32_t a, int32_t b)
{
    return (int32_t)((uint32_t)a - (uint32_t)b);
}

static inline int32_t sd_mul32(int32_t a, int32_t b)
{
    return (int32_t)((uint32_t)a * (uint32_t)b);
}

static inline int32_t sd_neg32(int32_t a)
{
    return (int32_t)(0u - (uint32_t)a);
}

static inline int64_t sd_mul_wide(int32_t a, int32_t b) /* exact 32 x 32 -> 64 bits */
{
    return (int64_t)a * (int64_t)b;
}

#if defined(__GNUC__)
/* Kept out of line: its frame then adds to the stack only on the rare slow paths. */
#define SD_OUT_OF_LINE __attribute__((noinline, unused)) static
#else
#define SD_OUT_OF_LINE static inline
#endif

SD_OUT_OF_LINE int64_t sd_floor_div(int64_t num, int64_t den)
{
    const int negative = num < 0;
    uint64_t n = negative ? 0u - (uint64_t)num : (uint64_t)num;
    const uint64_t d = (uint64_t)den;
    uint64_t q = 0u;
    uint64_t r = 0u;
    int i;
    if (n < d) {
        q = 0u;
        r = n;
    } else {
        for (i = 63; i >= 0; i--) {
            r = (r << 1) | ((n >> i) & 1u);
            q <<= 1;
            if (r >= d) {
                r -= d;
                q |= 1u;
            }
        }
    }
    if (!negative) {
        return (int64_t)q;
    }
    return (int64_t)(0u - q - (r != 0u ? 1u : 0u)); /* floor of a negative quotient */
}

static inline int64_t sd_round_shift(int64_t v, int s, int mode)  /* v * 2^-s rounded by mode */
{
    int64_t q, r, half;
    if (s <= 0) {
        return sd_lsl(v, -s);
    }
    if (s > 62) {
        s = 62;
    }
    q = sd_asr(v, s);
    r = v - sd_lsl(q, s);
    half = (int64_t)1 << (s - 1);
    switch (mode) {
    case SD_FLOOR:
        return q;
    case SD_CEILING:
        return q + (r > 0);
    case SD_ZERO:
        return q + (r > 0 && v < 0);
    case SD_NEAREST:
        return q + (r >= half);
    case SD_ROUND:
        return q + (r > half || (r == half && v >= 0));
    default:
        return q + (r > half || (r == half && (q & 1) == 1));
    }
}

/* Saturate or wrap into a word-bit type; *hit is raised when v was out of range. */
static inline int64_t sd_overflow(int64_t v, int word, int is_signed, int omode, uint32_t *hit)
{
    const int64_t lo = is_signed ? -((int64_t)1 << (word - 1)) : 0;
    const int64_t hi = is_signed ? ((int64_t)1 << (word - 1)) - 1 : ((int64_t)1 << word) - 1;
    const uint64_t mask = ((uint64_t)1 << word) - 1u;
    if (v < lo || v > hi) {
        *hit += 1u;
    }
    if (omode == SD_SATURATE) {
        return v < lo ? lo : (v > hi ? hi : v);
    }
    if (is_signed) {
        return (int64_t)(((uint64_t)v - (uint64_t)lo) & mask) + lo;
    }
    return (int64_t)((uint64_t)v & mask);
}

/* xp.cast: quantize (shift s, rounding mode), then overflow; counted in *count. */
static inline int64_t sd_cast(int64_t v, int s, int mode, int word, int is_signed, int omode,
                       uint32_t *count)
{
    return sd_overflow(sd_round_shift(v, s, mode), word, is_signed, omode, count);
}

static inline int64_t sd_round_division(int64_t num, int64_t den, int mode)  /* den > 0 */
{
    const int64_t q = sd_floor_div(num, den);
    const int64_t r2 = 2 * (num - q * den);
    switch (mode) {
    case SD_FLOOR:
        return q;
    case SD_CEILING:
        return q + (r2 > 0);
    case SD_ZERO:
        return q + (r2 > 0 && q < 0);
    case SD_NEAREST:
        return q + (r2 >= den);
    case SD_ROUND:
        return q + (r2 > den || (r2 == den && q >= 0));
    default:
        return q + (r2 > den || (r2 == den && (q & 1) == 1));
    }
}

/* cast(a / b) with one rounding; a zero denominator gives the extreme of the numerator's
 * sign (counted as an overflow). */
static inline int64_t sd_div_cast(int64_t a, int64_t b, int s_num, int s_den, int mode, int word,
                           int is_signed, int omode, uint32_t *count)
{
    int64_t num = sd_shl(a, s_num);
    int64_t den = sd_shl(b, s_den);
    int64_t q;
    if (den < 0) {
        num = sd_neg(num);
        den = sd_neg(den);
    }
    if (den == 0) {
        q = num >= 0 ? ((int64_t)1 << 62) : -((int64_t)1 << 62);
    } else {
        q = sd_round_division(num, den, mode);
    }
    return sd_overflow(q, word, is_signed, omode, count);
}

/* cast(sqrt(a)): isqrt(a 2^s) 2^up, digit by digit over nbits result bits; a negative
 * radicand gives 0 and counts as an overflow. */
static inline int64_t sd_sqrt_cast(int64_t a, int s, int up, int nbits, int mode, int word,
                            int is_signed, int omode, uint32_t *count)
{
    int64_t n = sd_shl(a < 0 ? 0 : a, s);
    int64_t root = 0;
    int i;
    uint32_t hit = 0;
    int64_t out;
#if defined(SDTRACK_UNROLL)
    SD_UNROLL
    for (i = 0; i < nbits; i++) {  /* branch-free (see SD_UNROLL) */
        const int64_t bit = (int64_t)1 << (2 * (nbits - 1 - i));
        const int64_t t = root + bit;
        const int64_t take = -(int64_t)(n >= t);
        n -= t & take;
        root = (root >> 1) + (bit & take);
    }
#else
    for (i = 0; i < nbits; i++) {
        const int64_t bit = (int64_t)1 << (2 * (nbits - 1 - i));
        const int64_t t = root + bit;
        if (n >= t) {
            n -= t;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
    }
#endif
    if (mode == SD_CEILING) {
        root += n > 0;
    } else if (mode != SD_FLOOR && mode != SD_ZERO) {
        root += n > root;
    }
    out = sd_overflow(sd_shl(root, up), word, is_signed, omode, &hit);
    if (hit != 0u || a < 0) {
        *count += 1u;
    }
    return out;
}

/* Wrap into (-pi_q, pi_q] with the quantized pi of the angle's own type. */
static inline int64_t sd_wrap_angle(int64_t a, int64_t pi_raw, int64_t two_pi_raw)
{
    int64_t k;
    if (a <= pi_raw && a > pi_raw - two_pi_raw) {
        return a; /* already in range: the common case needs no division */
    }
    k = sd_neg(sd_floor_div(sd_sub(pi_raw, a), two_pi_raw));
    return sd_sub(a, sd_mul(k, two_pi_raw));
}
