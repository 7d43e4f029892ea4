/* sdtrack_kernel: every loop of a batch through the blocks of loop.c. The including file
 * defines KERNEL_FULL (the widest block's kernel_block), KERNEL_FULL_W (its lanes) and, when
 * the last n_loops mod KERNEL_FULL_W loops run one at a time, KERNEL_TAIL (the one-lane
 * block; the same bits: the lanes are independent).
 *
 * states (B, N+1, n) and inputs (B, N, p) are written when keep != 0; acc (B, 5 + p) is
 * folded when track != 0; tm (n_tm, N+1, columns) is followed when timed != 0, the states at
 * the sample instants written to xs if given; counts (B, signals + counters) receives the
 * fixed-point overflow counts, then the status counters of the law's externs. ref and par
 * hold REF_T and PAR_T values; hp the hold's parameters, a row of hs values per loop (hs = 0:
 * one row shared by all loops); ctx is the law's run context (NULL for the traced laws). */
void sdtrack_kernel(int64_t n_loops, int64_t n_steps, const double *x0, const void *ref,
                    int64_t n_ref, const double *ref_pos, const void *par, int64_t n_par,
                    const double *hp, int64_t hs, const double *lim, int64_t n_lim,
                    const double *noise,
                    int64_t noisy, double period, double *states, double *inputs, int64_t keep,
                    double *acc, int64_t track, int64_t steady_k, const double *tm,
                    int64_t n_tm, int64_t timed, double *xs, int64_t *counts,
                    const void *ctx)
{
#ifdef KERNEL_TAIL
    const int64_t full = n_loops - n_loops % KERNEL_FULL_W;
#else
    const int64_t full = n_loops;
#endif
    KERNEL_FULL(0, full, n_steps, x0, (const REF_T *)ref, n_ref, ref_pos, (const PAR_T *)par,
                n_par, hp, hs, lim, n_lim, noise, noisy, period, states, inputs, keep, acc, track,
                steady_k, tm, n_tm, timed, xs, counts, ctx);
#ifdef KERNEL_TAIL
    KERNEL_TAIL(full, n_loops, n_steps, x0, (const REF_T *)ref, n_ref, ref_pos,
                (const PAR_T *)par, n_par, hp, hs, lim, n_lim, noise, noisy, period, states, inputs,
                keep, acc, track, steady_k, tm, n_tm, timed, xs, counts, ctx);
#endif
}
