/* The PIL program: replays the recorded raw samples through sdtrack_step and prints every
 * raw output (and the SysTick count of the whole replay) through semihosting. */
#include <stdio.h>
#include <stdlib.h>

#include "sdtrack_law.h"
#include "pil_data.h"

#ifdef PIL_NO_LAW /* the same program without the law: its flash is the baseline */
void sdtrack_init(sdtrack_state *s)
{
    s->started = 0;
}

void sdtrack_step(sdtrack_state *s, const sdtrack_raw y[SDTRACK_NX],
                  const sdtrack_raw ref[2][SDTRACK_NDER][SDTRACK_NZ], sdtrack_raw u[SDTRACK_NU])
{
    int j;
    for (j = 0; j < SDTRACK_NU; j++) {
        u[j] = y[j] + ref[1][0][0] + s->started;
    }
}
#endif

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

int main(void)
{
    static sdtrack_state law;
    sdtrack_raw u[SDTRACK_NU];
    uint32_t ticks = 0u;
    int k, j;
    sdtrack_init(&law);
    for (k = 0; k < PIL_STEPS; k++) {
        uint32_t before, after;
        SYST_RVR = 0x00FFFFFFu;
        SYST_CVR = 0u;
        SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
        before = SYST_CVR;
        sdtrack_step(&law, pil_y[k], pil_ref[k], u);
        after = SYST_CVR;
        SYST_CSR = 0u;
        ticks += (before - after) & 0x00FFFFFFu;
        printf("u %d", k);
        for (j = 0; j < SDTRACK_NU; j++) {
            printf(" %ld", (long)u[j]);
        }
        printf("\n");
    }
    printf("ticks %lu\n", (unsigned long)ticks);
    printf("state %lu\n", (unsigned long)sizeof(sdtrack_state));
    printf("overflows");
    for (j = 0; j < SDTRACK_NSIGNALS; j++) {
        printf(" %lu", (unsigned long)law.overflows[j]);
    }
    printf("\n");
    return 0;
}
