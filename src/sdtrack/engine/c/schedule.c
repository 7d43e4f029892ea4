/* The timing model's scheduler: the statement-for-statement twin of
 * sdtrack.run.timing._schedule_loops (the same bits, tests/test_timing.py). For each loop, step by
 * step: the release, the job, the write of its output and what reaches the plant (policy 0
 * skip, 1 hold, 2 abort). Arrays are C-contiguous: offset, comp (B, N+1) doubles, lost_s,
 * lost_a (B, N+1) bytes, tm (B, N+1, SD_COLUMNS) doubles, zero on entry. */
#include <math.h>
#include <stdint.h>

#define SD_COLUMNS 11
enum { C_INTERVAL, C_REMAINING, C_FRESH, C_OFFSET, C_D1, C_D2, C_RUN, C_PRE, C_APPLY, C_DELAY,
       C_GRID };

void sdtrack_schedule(int64_t n_loops, int64_t n1, const double *offset, const double *comp,
                      const uint8_t *lost_s, const uint8_t *lost_a, double T, int64_t policy,
                      double rho, double *tm)
{
    const int64_t N = n1 - 1;
    int64_t b, k;
    for (b = 0; b < n_loops; b++) {
        const double *off = offset + b * n1;
        const double *cp = comp + b * n1;
        const uint8_t *ls = lost_s + b * n1;
        const uint8_t *la = lost_a + b * n1;
        double *row = tm + b * n1 * SD_COLUMNS;
        double busy = -INFINITY; /* completion time of the job in progress */
        double late = NAN;       /* completion of an overrunning job whose output waits */
        int late_lost = 0;
        int64_t last = 0;        /* the last step the law ran */
        double wrote = 0.0;      /* board time from the last run's sample to its write */
        int64_t glo, most, cnt;
        for (k = 0; k < n1; k++) {
            double *r = row + k * SD_COLUMNS;
            const double sk = (double)k * T + off[k]; /* the actual instant (plant time) */
            const double nxt = k < N ? (double)(k + 1) * T + off[k + 1] : INFINITY;
            const double s_last = (double)last * T + off[last];
            const int waiting = !isnan(late);
            const int pre = waiting && late <= sk;
            int run = busy <= sk;
            double d1 = 0.0;
            int apply = 0;
            double c, board_k, board_last;
            int fits;
            if (policy == 0 && waiting && !pre && late < nxt) { /* skip: applied when done */
                d1 = late - sk;
                apply = !late_lost;
                late = NAN;
            }
            r[C_PRE] = (pre && !late_lost) ? 1.0 : 0.0;
            if (pre) {
                wrote = (1.0 + rho) * (sk - s_last);
                late = NAN;
            }
            r[C_DELAY] = k > 0 ? wrote : 0.0;
            c = cp[k];
            fits = c < nxt - sk;
            if (run && fits) {
                d1 = c;
                apply = !la[k];
            }
            if (run) {
                busy = sk + c;
            }
            if (policy == 2) {
                if (run && !fits) {
                    run = 0;
                    busy = nxt;
                }
            } else if (run && !fits) {
                late = sk + c;
                late_lost = la[k] != 0;
            }
            if (k == 0) {
                run = 1; /* the first step always counts (U_0) */
            }
            if (run) {
                wrote = (1.0 + rho) * c;
            }
            board_k = (1.0 + rho) * off[k] + rho * (double)k * T; /* sigma_k - k T */
            board_last = (1.0 + rho) * off[last] + rho * (double)last * T;
            r[C_INTERVAL] = (double)(k - last) * T + (board_k - board_last);
            r[C_REMAINING] = T - board_k;
            r[C_FRESH] = (run && !ls[k]) ? 1.0 : 0.0;
            r[C_OFFSET] = off[k];
            if (k < N) {
                r[C_D1] = d1;
                r[C_D2] = T + (off[k + 1] - off[k]) - d1;
            }
            r[C_RUN] = run ? 1.0 : 0.0;
            r[C_APPLY] = apply ? 1.0 : 0.0;
            if (run) {
                last = k;
            }
        }
        row[C_INTERVAL] = T;
        /* the most grid instants g T one step [s_k, s_{k+1}) holds, by the loop's own test */
        glo = 1;
        most = 0;
        for (k = 0; k < N; k++) {
            cnt = 0;
            while (glo + cnt <= N && (double)(glo + cnt - k - 1) * T - off[k + 1] < 0.0) {
                cnt++;
            }
            most = cnt > most ? cnt : most;
            glo += cnt;
        }
        for (k = 0; k < n1; k++) {
            row[k * SD_COLUMNS + C_GRID] = (double)most;
        }
    }
}
