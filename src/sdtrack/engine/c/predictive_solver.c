/* The multistep predictive SD law's solver (P1) in C (docs/predictive.md): the law's one
 * implementation. Written as loops over small arrays rather than traced: a Gauss-Newton
 * iteration over 2H inputs and 2MH residuals would unroll into tens of thousands of
 * straight-line operations at H = 10 (the normal equations alone are (2MH)(2H)^2/2
 * products).
 *
 * Notation: positions are complex numbers P = x1 + i x2. Over a hold interval with speed v,
 * heading theta and input (a, w) held, the displacement after tau is (the exact ZOH of the
 * unicycle (25))
 *
 *     D(tau) = int_0^tau (v + a s) e^{i (theta + w s)} ds = v J0 + a J1,
 *     J_n(tau) = int_0^tau s^n e^{i (theta + w s)} ds,
 *
 * with, for phi = w tau / 2 and e = e^{i (theta + phi)},
 *
 *     J0 = tau sinc(phi) e,  J1 = tau^2/2 (sinc + i g) e,  J2 = tau^3/4 (sinc + h + 2 i g) e,
 *
 * g(phi) = (sin phi - phi cos phi)/phi^2, h(phi) = ((phi^2 - 2) sin phi + 2 phi cos phi)/phi^3
 * (their series below |phi| = 0.5). The derivatives are dD/dv = J0, dD/dtheta = i D,
 * dD/da = J1, dD/dw = i (v J1 + a J2): the Jacobian of the predicted positions is exact.
 * Complex numbers are pairs of reals, every product written (a c - b d) + i (a d + b c), a
 * real factor promoted to (x + 0 i) first; compiled with -ffp-contract=off.
 *
 * Every function is static and works on the caller's arrays (the work struct): no heap.
 * Two files include this text: engine/c/predictive_extern.c (the law's one period, which
 * the simulation's loop calls as an extern and the deliverable sdtrack_law.c that `sdtrack
 * codegen` writes holds) and engine/c/predictive.c (its pieces for the host's tests).
 *
 * The real type sd_real is SD_REAL: double unless SD_FLOAT32 is defined before this text
 * (the deliverable's float32 build, for a single-precision FPU such as the Cortex-M4's).
 * SD_K(x) writes the literal x in that type (0.5 or 0.5f) and SD_SIN ... SD_FLOOR are the
 * <math.h> functions of that type, so that a float build has no double operation in it. In
 * double every macro gives the text the solver had before it had them (the same bits).
 * SD_TINY and SD_HUGE are the guards of a vanishing pivot and of an infinite bound (1e-300
 * and 1e300 do not exist in float: 1e-30f and 1e30f). The QP's three relative tolerances
 * are 1e-10 (a multiplier), 1e-12 (feasibility) and 1e-13 (a redundant floor's pivot) in
 * double, far above its rounding (2^-53 = 1.1e-16); in float (2^-24 = 6e-8) those values
 * would be below one rounding, so they are about 100, 10 and 100 float roundings: 1e-5,
 * 1e-6 and 1e-5 (on the paper scenario at H = 5 and 10 the float inputs are the same with
 * the double values: the tolerances do not bind there). */
#include <math.h>
#include <stdint.h>

#ifdef SD_FLOAT32
#define SD_REAL float
#define SD_K(x) x##f
#define SD_SIN sinf
#define SD_COS cosf
#define SD_SQRT sqrtf
#define SD_FABS fabsf
#define SD_ATAN2 atan2f
#define SD_FLOOR floorf
#define SD_TINY 1e-30f
#define SD_HUGE 1e30f
#define SD_QP_TOL 1e-5f
#define SD_FEAS_TOL 1e-6f
#define SD_REDUNDANT 1e-5f
#else
#define SD_REAL double
#define SD_K(x) x
#define SD_SIN sin
#define SD_COS cos
#define SD_SQRT sqrt
#define SD_FABS fabs
#define SD_ATAN2 atan2
#define SD_FLOOR floor
#define SD_TINY 1e-300
#define SD_HUGE 1e300
#define SD_QP_TOL 1e-10
#define SD_FEAS_TOL 1e-12
#define SD_REDUNDANT 1e-13
#endif
typedef SD_REAL sd_real;

#ifndef SDTRACK_CPLX
#define SDTRACK_CPLX
typedef struct {
    sd_real re, im;
} sdtrack_cplx;
#endif
typedef sdtrack_cplx cplx;
static cplx cx(sd_real re, sd_real im)
{
    cplx r;
    r.re = re;
    r.im = im;
    return r;
}

static cplx cmul(cplx a, cplx b)
{
    return cx(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re);
}

static cplx rmul(sd_real x, cplx b) /* a float times a complex: x promoted to x + 0 i */
{
    return cmul(cx(x, SD_K(0.0)), b);
}

static cplx cadd(cplx a, cplx b)
{
    return cx(a.re + b.re, a.im + b.im);
}

static cplx csub(cplx a, cplx b)
{
    return cx(a.re - b.re, a.im - b.im);
}

/* Python's max(a, b) and min(a, b): the first argument unless the second beats it. */
static sd_real pmax(sd_real a, sd_real b)
{
    return b > a ? b : a;
}

static sd_real pmin(sd_real a, sd_real b)
{
    return b < a ? b : a;
}

#define N_SERIES 10
#define SERIES_BELOW SD_K(0.5)

typedef struct {
    const sd_real *sinc, *g, *h; /* the series coefficients, from the Python module */
} series;

static void shape_functions(const series *c, sd_real phi, sd_real *sinc, sd_real *g, sd_real *h)
{
    if (SD_FABS(phi) < SERIES_BELOW) {
        const sd_real s2 = phi * phi;
        sd_real a = c->sinc[N_SERIES - 1], b = c->g[N_SERIES - 1], d = c->h[N_SERIES - 1];
        int n;
        for (n = N_SERIES - 2; n >= 0; n--) {
            a = a * s2 + c->sinc[n];
            b = b * s2 + c->g[n];
            d = d * s2 + c->h[n];
        }
        *sinc = a;
        *g = phi * b;
        *h = d;
        return;
    }
    {
        const sd_real sp = SD_SIN(phi), cp = SD_COS(phi);
        *sinc = sp / phi;
        *g = (sp - phi * cp) / (phi * phi);
        *h = ((phi * phi - SD_K(2.0)) * sp + SD_K(2.0) * phi * cp) / (phi * phi * phi);
    }
}

static void zoh_moments(const series *c, sd_real theta, sd_real w, sd_real tau, cplx *j0, cplx *j1,
                        cplx *j2)
{
    const sd_real phi = SD_K(0.5) * w * tau;
    sd_real sinc, g, h;
    cplx e;
    shape_functions(c, phi, &sinc, &g, &h);
    e = cx(SD_COS(theta + phi), SD_SIN(theta + phi));
    *j0 = rmul(tau * sinc, e);
    *j1 = cmul(rmul(SD_K(0.5) * tau * tau, cx(sinc, g)), e);
    *j2 = cmul(rmul(SD_K(0.25) * tau * tau * tau, cx(sinc + h, SD_K(2.0) * g)), e);
}

typedef struct {
    const cplx *zref, *zvel;
    sd_real period, terminal;
    int64_t n_pts, horizon;
    const series *c;
} problem;

static sd_real residuals(const problem *pb, const sd_real x[4], const sd_real *u, int64_t k0,
                        sd_real *r, sd_real *jac, cplx *dp, int want_jac)
{
    const int64_t horizon = pb->horizon, n_pts = pb->n_pts, n = 2 * horizon;
    const sd_real period = pb->period, dt = period / (sd_real)n_pts;
    cplx p = cx(x[0], x[1]), eth, zd, e;
    sd_real v = x[2], th = x[3], cost = SD_K(0.0);
    int64_t q = 0, i, m, col, ll;
    for (i = 0; i < n; i++) dp[i] = cx(SD_K(0.0), SD_K(0.0));
    for (i = 0; i < horizon; i++) {
        const sd_real a = u[2 * i], w = u[2 * i + 1];
        for (m = 1; m <= n_pts; m++) {
            const sd_real tau = (sd_real)m * dt;
            cplx j0, j1, j2, d;
            zoh_moments(pb->c, th, w, tau, &j0, &j1, &j2);
            d = cadd(rmul(v, j0), rmul(a, j1));
            e = csub(cadd(p, d), pb->zref[k0 + q + 1]);
            r[2 * q] = e.re;
            r[2 * q + 1] = e.im;
            cost += SD_K(0.5) * (e.re * e.re + e.im * e.im);
            if (want_jac) {
                const cplx jd = cmul(cx(SD_K(0.0), SD_K(1.0)), d);
                cplx gw;
                sd_real *r0 = jac + 2 * q * n, *r1 = jac + (2 * q + 1) * n;
                for (col = 0; col < n; col++) {
                    r0[col] = SD_K(0.0);
                    r1[col] = SD_K(0.0);
                }
                for (ll = 0; ll < i; ll++) {
                    const cplx ga = cadd(dp[2 * ll], cmul(j0, cx(period, SD_K(0.0))));
                    const cplx gl = cadd(dp[2 * ll + 1], cmul(jd, cx(period, SD_K(0.0))));
                    r0[2 * ll] = ga.re;
                    r1[2 * ll] = ga.im;
                    r0[2 * ll + 1] = gl.re;
                    r1[2 * ll + 1] = gl.im;
                }
                gw = cmul(cx(SD_K(0.0), SD_K(1.0)), cadd(rmul(v, j1), rmul(a, j2)));
                r0[2 * i] = j1.re;
                r1[2 * i] = j1.im;
                r0[2 * i + 1] = gw.re;
                r1[2 * i + 1] = gw.im;
                if (m == n_pts) {
                    for (ll = 0; ll < i; ll++) {
                        dp[2 * ll] = cadd(dp[2 * ll], cmul(j0, cx(period, SD_K(0.0))));
                        dp[2 * ll + 1] = cadd(dp[2 * ll + 1], cmul(jd, cx(period, SD_K(0.0))));
                    }
                    dp[2 * i] = j1;
                    dp[2 * i + 1] = gw;
                }
            }
            if (m == n_pts) p = cadd(p, d);
            q++;
        }
        v = v + a * period;
        th = th + w * period;
    }
    /* terminal flat velocity z' = v e^{i th}: dz'/da_l = T e^{i th}, dz'/dw_l = i z' T */
    eth = cx(SD_COS(th), SD_SIN(th));
    zd = rmul(v, eth);
    e = rmul(pb->terminal * period, csub(zd, pb->zvel[k0 / n_pts + horizon]));
    r[2 * q] = e.re;
    r[2 * q + 1] = e.im;
    cost += SD_K(0.5) * (e.re * e.re + e.im * e.im);
    if (want_jac) {
        const sd_real tpp = pb->terminal * period * period;
        const cplx ga = rmul(tpp, eth);
        const cplx gw = cmul(rmul(tpp, cx(SD_K(0.0), SD_K(1.0))), zd);
        sd_real *r0 = jac + 2 * q * n, *r1 = jac + (2 * q + 1) * n;
        for (ll = 0; ll < horizon; ll++) {
            r0[2 * ll] = ga.re;
            r1[2 * ll] = ga.im;
            r0[2 * ll + 1] = gw.re;
            r1[2 * ll + 1] = gw.im;
        }
    }
    return cost;
}

static void project(sd_real *u, int64_t n, sd_real v0, sd_real period, sd_real lim1, sd_real lim2,
                    sd_real v_min, sd_real *lo, sd_real *hi)
{
    sd_real v = v0;
    int64_t i;
    for (i = 0; i < n / 2; i++) {
        sd_real lo_a = pmax(-lim1, (v_min - v) / period);
        lo_a = pmin(lo_a, lim1);
        lo[2 * i] = lo_a;
        hi[2 * i] = lim1;
        lo[2 * i + 1] = -lim2;
        hi[2 * i + 1] = lim2;
        u[2 * i] = pmin(pmax(u[2 * i], lo_a), lim1);
        u[2 * i + 1] = pmin(pmax(u[2 * i + 1], -lim2), lim2);
        v = v + u[2 * i] * period;
    }
}

/* The leading n x n block of a (row stride ld) overwritten by its Cholesky factor. Returns
 * -1, or the first column j whose pivot is at most rel_tol times a[j][j] (the factor stops
 * there; -INFINITY: never stop, a pivot below 1e-300 is taken as 1e-300). */
static int64_t cholesky_factor(sd_real *a, int64_t ld, int64_t n, sd_real rel_tol)
{
    int64_t i, j, k;
    for (j = 0; j < n; j++) {
        sd_real s = a[j * ld + j], d;
        for (k = 0; k < j; k++) s -= a[j * ld + k] * a[j * ld + k];
        if (s <= rel_tol * (SD_FABS(a[j * ld + j]) + SD_TINY)) return j;
        d = SD_SQRT(pmax(s, SD_TINY));
        a[j * ld + j] = d;
        for (i = j + 1; i < n; i++) {
            s = a[i * ld + j];
            for (k = 0; k < j; k++) s -= a[i * ld + k] * a[j * ld + k];
            a[i * ld + j] = s / d;
        }
    }
    return -1;
}

/* Solve L L' x = b with the factor of cholesky_factor (x may be b). */
static void cholesky_subst(const sd_real *a, int64_t ld, int64_t n, const sd_real *b, sd_real *x)
{
    int64_t i, k;
    for (i = 0; i < n; i++) {
        sd_real s = b[i];
        for (k = 0; k < i; k++) s -= a[i * ld + k] * x[k];
        x[i] = s / a[i * ld + i];
    }
    for (i = n - 1; i >= 0; i--) {
        sd_real s = x[i];
        for (k = i + 1; k < n; k++) s -= a[k * ld + i] * x[k];
        x[i] = s / a[i * ld + i];
    }
}

static sd_real effort(const sd_real *u, int64_t n, sd_real weight)
{
    sd_real s = SD_K(0.0);
    int64_t i;
    for (i = 0; i < n; i++) s += u[i] * u[i];
    return SD_K(0.5) * weight * s;
}

typedef struct {
    sd_real *r, *jac, *trial, *lo, *hi, *a, *g, *du, *u, *slack, *hf, *rhs, *y, *z, *sm, *lam,
        *step;
    int64_t *fixed, *on_floor, *free_idx, *rowj;
    cplx *dp;
} work;

/* The Gauss-Newton subproblem of (P1) by a primal active-set method (a: n x n, g, lo, hi: n,
 * slack: H):
 *
 *     min  d' A d / 2 + g' d   s.t.  lo <= d <= hi,
 *                                    T (d[0] + d[2] + ... + d[2 j]) + slack[j] >= 0  (j < H)
 *
 * (d[2 i] moves a_i: the speed floors V_{j+1} >= V_min along the step; lo <= 0 <= hi and
 * slack >= 0, so that d = 0 is feasible). It starts from d = 0 with the constraints active
 * there. Each pass solves the equality-constrained problem of the working set on the free
 * inputs by range space (Cholesky of A on them, then of the active floors' Schur
 * complement). It moves towards that solution up to the first constraint in the way and
 * adds that constraint; or, at the solution, it drops the constraint with the most negative
 * multiplier, and it stops when none is negative (the KKT conditions hold). An active floor
 * whose row on the free inputs is implied by the other active floors' is left out. At most
 * max_changes passes, and d is feasible wherever it stops, to SD_FEAS_TOL of the bounds'
 * scale: a step that would cross a constraint by less does not stop at it, so that rounding
 * cannot make a degenerate constraint enter and leave the working set in turn. Returns the
 * number of passes, negated when it stopped at max_changes. */
static int64_t qp_step(const sd_real *a, const sd_real *g, const sd_real *lo, const sd_real *hi,
                       const sd_real *slack, sd_real period, sd_real *d, int64_t n,
                       int64_t max_changes, const work *wk)
{
    const int64_t horizon = n / 2;
    int64_t *fixed = wk->fixed, *on_floor = wk->on_floor, *free_idx = wk->free_idx;
    int64_t *rowj = wk->rowj;
    sd_real *hf = wk->hf, *rhs = wk->rhs, *y = wk->y, *z = wk->z, *sm = wk->sm, *lam = wk->lam;
    sd_real *step = wk->step;
    sd_real scale = SD_K(0.0), tol, bscale = SD_K(1.0), ftol;
    int64_t changes = 0, i, j, k, r, c, p, q, ll;
    for (i = 0; i < n; i++) {
        d[i] = SD_K(0.0);
        fixed[i] = lo[i] >= SD_K(0.0) ? -1 : (hi[i] <= SD_K(0.0) ? 1 : 0);
    }
    for (j = 0; j < horizon; j++) on_floor[j] = slack[j] <= SD_K(0.0) ? 1 : 0;
    for (i = 0; i < n; i++) scale = pmax(scale, SD_FABS(g[i]));
    tol = SD_QP_TOL * scale + SD_TINY;
    for (i = 0; i < n; i++) { /* feasibility tolerance: a constraint blocks a step past it */
        if (-lo[i] > bscale && lo[i] > -SD_HUGE) bscale = -lo[i];
        if (hi[i] > bscale && hi[i] < SD_HUGE) bscale = hi[i];
    }
    ftol = SD_FEAS_TOL * bscale;
    while (changes < max_changes) {
        int64_t nf = 0, m = 0, redundant = -1, block = -1, drop = -1;
        sd_real alpha = SD_K(1.0), value = SD_K(0.0), slope = SD_K(0.0), worst;
        changes += 1;
        for (i = 0; i < n; i++)
            if (fixed[i] == 0) free_idx[nf++] = i;
        for (r = 0; r < nf; r++) { /* the free inputs' block of A and right-hand side */
            sd_real s;
            i = free_idx[r];
            s = -g[i];
            for (k = 0; k < n; k++)
                if (fixed[k] != 0) s -= a[i * n + k] * d[k];
            rhs[r] = s;
            for (c = 0; c <= r; c++) hf[r * n + c] = a[i * n + free_idx[c]];
        }
        cholesky_factor(hf, n, nf, -INFINITY);
        cholesky_subst(hf, n, nf, rhs, y);
        for (j = 0; j < horizon; j++) { /* the active floors' rows: z = A_FF^-1 C' */
            if (on_floor[j] == 1) {
                sd_real t = slack[j], s;
                for (ll = 0; ll <= j; ll++)
                    if (fixed[2 * ll] != 0) t += period * d[2 * ll];
                for (r = 0; r < nf; r++)
                    rhs[r] = (free_idx[r] % 2 == 0 && free_idx[r] / 2 <= j) ? period : SD_K(0.0);
                cholesky_subst(hf, n, nf, rhs, z + m * n);
                s = -t;
                for (r = 0; r < nf; r++) s -= rhs[r] * y[r];
                lam[m] = s;
                rowj[m] = j;
                m += 1;
            }
        }
        for (p = 0; p < m; p++) /* their Schur complement S = C A_FF^-1 C' */
            for (q = 0; q <= p; q++) {
                sd_real s = SD_K(0.0);
                for (r = 0; r < nf; r++)
                    if (free_idx[r] % 2 == 0 && free_idx[r] / 2 <= rowj[q])
                        s += period * z[p * n + r];
                sm[p * horizon + q] = s;
            }
        /* a floor implied by the others */
        redundant = cholesky_factor(sm, horizon, m, SD_REDUNDANT);
        if (redundant >= 0) {
            on_floor[rowj[redundant]] = 0;
            continue;
        }
        cholesky_subst(sm, horizon, m, lam, lam);
        for (i = 0; i < n; i++) step[i] = SD_K(0.0);
        for (r = 0; r < nf; r++) { /* the working set's solution d_F = y + Z lam */
            sd_real s = y[r];
            for (p = 0; p < m; p++) s += z[p * n + r] * lam[p];
            step[free_idx[r]] = s - d[free_idx[r]];
        }
        for (r = 0; r < nf; r++) { /* the first constraint in the way */
            i = free_idx[r];
            if (step[i] < SD_K(0.0) && d[i] + alpha * step[i] < lo[i] - ftol) {
                alpha = pmax((lo[i] - d[i]) / step[i], SD_K(0.0));
                block = i;
            } else if (step[i] > SD_K(0.0) && d[i] + alpha * step[i] > hi[i] + ftol) {
                alpha = pmax((hi[i] - d[i]) / step[i], SD_K(0.0));
                block = i;
            }
        }
        for (j = 0; j < horizon; j++) {
            value += period * d[2 * j];
            slope += period * step[2 * j];
            if (on_floor[j] == 0 && slope < SD_K(0.0) &&
                value + slack[j] + alpha * slope < -period * ftol) {
                alpha = pmax((value + slack[j]) / -slope, SD_K(0.0));
                block = n + j;
            }
        }
        for (r = 0; r < nf; r++) {
            i = free_idx[r];
            d[i] = d[i] + alpha * step[i];
        }
        if (block >= n) {
            on_floor[block - n] = 1;
            continue;
        }
        if (block >= 0) {
            if (step[block] < SD_K(0.0)) {
                fixed[block] = -1;
                d[block] = lo[block];
            } else {
                fixed[block] = 1;
                d[block] = hi[block];
            }
            continue;
        }
        worst = -tol; /* at the working set's solution: the most negative multiplier */
        for (p = 0; p < m; p++)
            if (lam[p] < worst) {
                worst = lam[p];
                drop = n + rowj[p];
            }
        for (i = 0; i < n; i++) {
            if (fixed[i] != 0) {
                sd_real s = g[i], mu;
                for (k = 0; k < n; k++) s += a[i * n + k] * d[k];
                if (i % 2 == 0)
                    for (p = 0; p < m; p++)
                        if (i / 2 <= rowj[p]) s -= period * lam[p];
                mu = fixed[i] < 0 ? s : -s;
                if (mu < worst) {
                    worst = mu;
                    drop = i;
                }
            }
        }
        if (drop < 0) return changes;
        if (drop >= n)
            on_floor[drop - n] = 0;
        else
            fixed[drop] = 0;
    }
    return -changes;
}

/* The work arrays' sizes: the QP's for n = 2H inputs, and all of gauss_newton's for a
 * horizon H and M points per period (residuals, Jacobian, trial, bounds, gradient, step,
 * plan, normal matrix, floor slacks, then the QP's), in reals and int64s. */
#define SD_QP_DOUBLES(n) ((n) * (n) + 3 * (n) + (n) / 2 + (n) / 2 * (n) + (n) / 2 * ((n) / 2))
#define SD_QP_INTS(n) (2 * (n) + 2 * ((n) / 2))
#define SD_ROWS(h, m) (2 * (m) * (h) + 2)
#define SD_WORK_DOUBLES(h, m)                                                                  \
    (SD_ROWS(h, m) + SD_ROWS(h, m) * 2 * (h) + 12 * (h) + 4 * (h) * (h) + (h)                  \
     + SD_QP_DOUBLES(2 * (h)))

/* Where each work array of qp_step for n = 2H inputs lies in blocks of qp_doubles(n)
 * reals and qp_ints(n) int64s (one layout for the law's period, the tests'
 * entry point and the deliverable). */
static void qp_layout(work *wk, sd_real *mem, int64_t *imem, int64_t n)
{
    const int64_t h = n / 2;
    wk->hf = mem;
    wk->rhs = wk->hf + n * n;
    wk->y = wk->rhs + n;
    wk->step = wk->y + n;
    wk->lam = wk->step + n;
    wk->z = wk->lam + h;
    wk->sm = wk->z + h * n;
    wk->fixed = imem;
    wk->free_idx = imem + n;
    wk->on_floor = imem + 2 * n;
    wk->rowj = imem + 2 * n + h;
}

/* Returns how many subproblems stopped at the pass limit (qp_passes; 0: 4 n + 4). */
static int64_t gauss_newton(const problem *pb, const sd_real x[4], sd_real *u, int64_t k0,
                            int64_t iterations, sd_real damping, sd_real weight, sd_real lim1,
                            sd_real lim2, sd_real v_min, const work *wk, int64_t qp_passes,
                            sd_real max_dv, sd_real max_dth)
{
    const int64_t n = 2 * pb->horizon, horizon = pb->horizon, n_pts = pb->n_pts;
    const int64_t rows = 2 * n_pts * horizon + 2;
    const sd_real period = pb->period;
    sd_real *lo = wk->lo, *hi = wk->hi, *a = wk->a, *g = wk->g, *du = wk->du, *trial = wk->trial;
    sd_real *slack = wk->slack;
    const int64_t max_passes = qp_passes > 0 ? qp_passes : 4 * n + 4;
    int64_t it, i, j, q, capped = 0;
    for (i = 0; i < n; i++) du[i] = SD_K(0.0);
    project(u, n, x[2], period, lim1, lim2, v_min, lo, hi);
    for (it = 0; it < iterations; it++) {
        sd_real cost = residuals(pb, x, u, k0, wk->r, wk->jac, wk->dp, 1), step, c = SD_K(0.0);
        sd_real v = x[2];
        int half;
        cost += effort(u, n, weight);
        for (i = 0; i < n; i++) {
            g[i] = weight * u[i];
            for (j = 0; j < n; j++) a[i * n + j] = SD_K(0.0);
        }
        for (q = 0; q < rows; q++) { /* J'J, J'r; a row of period p has columns 0 ... 2p + 1 */
            const int64_t ncol = q < rows - 2 ? (n < 2 * (q / (2 * n_pts)) + 2 ? n
                                                  : 2 * (q / (2 * n_pts)) + 2) : n;
            const sd_real rq = wk->r[q];
            for (i = 0; i < ncol; i++) {
                const sd_real jqi = wk->jac[q * n + i];
                g[i] += jqi * rq;
                for (j = 0; j <= i; j++) a[i * n + j] += jqi * wk->jac[q * n + j];
            }
        }
        for (i = 0; i < n; i++) {
            for (j = 0; j < i; j++) a[j * n + i] = a[i * n + j];
            a[i * n + i] = a[i * n + i] * (SD_K(1.0) + damping) + weight + SD_K(1e-18);
        }
        for (i = 0; i < horizon; i++) { /* the step's bounds: limits, trust region; slack */
            lo[2 * i] = pmax(-lim1 - u[2 * i], -max_dv / period);
            hi[2 * i] = pmin(lim1 - u[2 * i], max_dv / period);
            lo[2 * i + 1] = pmax(-lim2 - u[2 * i + 1], -max_dth / period);
            hi[2 * i + 1] = pmin(lim2 - u[2 * i + 1], max_dth / period);
            v = v + u[2 * i] * period;
            slack[i] = pmax(v - v_min, SD_K(0.0)); /* below a floor no input can lift */
        }
        if (qp_step(a, g, lo, hi, slack, period, du, n, max_passes, wk) < 0) capped += 1;
        step = SD_K(1.0);
        for (half = 0; half < 5; half++) {
            for (i = 0; i < n; i++) trial[i] = u[i] + step * du[i];
            project(trial, n, x[2], period, lim1, lim2, v_min, lo, hi);
            c = residuals(pb, x, trial, k0, wk->r, wk->jac, wk->dp, 0);
            c += effort(trial, n, weight);
            if (c <= cost) break;
            step *= SD_K(0.5);
        }
        if (c <= cost)
            for (i = 0; i < n; i++) u[i] = trial[i];
        project(u, n, x[2], period, lim1, lim2, v_min, lo, hi);
    }
    return capped;
}

static void sd_input(const sd_real x[4], const sd_real z[2], const sd_real dz[2],
                     const sd_real dz1[2], sd_real phi21, sd_real phi22, sd_real period, sd_real *a,
                     sd_real *w)
{
    const sd_real e1 = x[2] * SD_COS(x[3]), e2 = x[2] * SD_SIN(x[3]);
    const sd_real t1 = dz1[0] + phi21 * (x[0] - z[0]) + phi22 * (e1 - dz[0]);
    const sd_real t2 = dz1[1] + phi21 * (x[1] - z[1]) + phi22 * (e2 - dz[1]);
    const sd_real pi = SD_K(3.141592653589793);
    sd_real turn = SD_ATAN2(t2, t1) - SD_ATAN2(e2, e1);
    turn = turn - SD_K(2.0) * pi * SD_FLOOR((turn + pi) / (SD_K(2.0) * pi));
    *a = (SD_SQRT(t1 * t1 + t2 * t2) - SD_SQRT(e1 * e1 + e2 * e2)) / period;
    *w = turn / period;
}

/* The work arrays of gauss_newton for a horizon H and M points per period in blocks of
 * SD_WORK_DOUBLES(H, M) reals, SD_QP_INTS(2 H) int64s and 2 H complex numbers (one
 * layout for the simulation's loop and the deliverable). */
static void work_layout(work *wk, sd_real *mem, int64_t *imem, cplx *dp, int64_t horizon,
                        int64_t n_pts)
{
    const int64_t n = 2 * horizon, rows = SD_ROWS(horizon, n_pts);
    wk->r = mem;
    wk->jac = wk->r + rows;
    wk->trial = wk->jac + rows * n;
    wk->lo = wk->trial + n;
    wk->hi = wk->lo + n;
    wk->g = wk->hi + n;
    wk->du = wk->g + n;
    wk->u = wk->du + n;
    wk->a = wk->u + n;
    wk->slack = wk->a + n * n;
    qp_layout(wk, wk->slack + horizon, imem, n);
    wk->dp = dp;
}
