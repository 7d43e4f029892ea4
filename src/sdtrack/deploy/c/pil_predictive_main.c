/* The PIL program of the predictive law: the closed loop on the target, from the
 * simulation's x(0) and reference preview, the plant integrated by the law's own exact ZOH
 * step (sdtrack_plant_step); prints every input's and state's bits, and the SysTick count
 * of the law's steps alone, through semihosting. The law's real type is the header's
 * sdtrack_real (double, or float for the float32 build on the M4's FPU); the program
 * prints with newlib's integer-only iprintf, so that it holds no double routine of its own
 * (the float32 image has none at all, and the flash baseline none of the law's). */
#include <stdio.h>
#include <string.h>

#include "sdtrack_law.h"
#include "pil_data.h"

#ifdef PIL_NO_LAW /* the same program without the law: its flash is the baseline */
void sdtrack_start(sdtrack_state *s, const sdtrack_real y[SDTRACK_NX],
                   const sdtrack_real zref[2 * SDTRACK_PREVIEW],
                   const sdtrack_real zvel[2 * (SDTRACK_H + 1)], sdtrack_real u[SDTRACK_NU])
{
    s->capped = 0;
    u[0] = y[0] + zref[2];
    u[1] = zref[0] + zvel[0];
}

void sdtrack_step(sdtrack_state *s, const sdtrack_real y[SDTRACK_NX],
                  const sdtrack_real zref[2 * SDTRACK_PREVIEW],
                  const sdtrack_real zvel[2 * (SDTRACK_H + 1)], sdtrack_real u[SDTRACK_NU])
{
    u[0] = y[1] + (sdtrack_real)s->capped;
    u[1] = zref[1] + zvel[1];
}

void sdtrack_plant_step(const sdtrack_real x[SDTRACK_NX], const sdtrack_real u[SDTRACK_NU],
                        sdtrack_real tau, sdtrack_real out[SDTRACK_NX])
{
    int j;
    for (j = 0; j < SDTRACK_NX; j++) out[j] = x[j] + tau * u[j % SDTRACK_NU];
}
#endif

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

/* The value's bits in hexadecimal, most significant first: 16 digits for a double, 8 for a
 * float. */
static void print_bits(sdtrack_real v)
{
#if SDTRACK_REAL_BITS == 64
    uint64_t b;
    memcpy(&b, &v, sizeof b);
    iprintf(" %08lx%08lx", (unsigned long)(b >> 32), (unsigned long)(b & 0xFFFFFFFFu));
#else
    uint32_t b;
    memcpy(&b, &v, sizeof b);
    iprintf(" %08lx", (unsigned long)b);
#endif
}

int main(void)
{
    static sdtrack_state law;
    sdtrack_real u[SDTRACK_NU], x[SDTRACK_NX];
    uint32_t ticks = 0u;
    int k, j;
    memcpy(x, pil_x0, sizeof x);
    for (k = 0; k < PIL_STEPS; k++) {
        uint32_t before, after;
        SYST_RVR = 0x00FFFFFFu;
        SYST_CVR = 0u;
        SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
        before = SYST_CVR;
        if (k == 0)
            sdtrack_start(&law, x, pil_zref, pil_zvel, u);
        else
            sdtrack_step(&law, x, pil_zref + 2 * k * SDTRACK_M, pil_zvel + 2 * k, u);
        after = SYST_CVR;
        SYST_CSR = 0u;
        ticks += (before - after) & 0x00FFFFFFu;
        iprintf("x %d", k);
        for (j = 0; j < SDTRACK_NX; j++) print_bits(x[j]);
        iprintf("\nu %d", k);
        for (j = 0; j < SDTRACK_NU; j++) print_bits(u[j]);
        iprintf("\n");
        sdtrack_plant_step(x, u, SDTRACK_PERIOD, x);
    }
    iprintf("x %d", PIL_STEPS);
    for (j = 0; j < SDTRACK_NX; j++) print_bits(x[j]);
    iprintf("\n");
    iprintf("ticks %lu\n", (unsigned long)ticks);
    iprintf("state %lu\n", (unsigned long)sizeof(sdtrack_state));
    iprintf("capped %ld\n", (long)law.capped);
    return 0;
}
