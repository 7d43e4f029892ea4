/* The PIL program: replays the recorded raw samples through sdtrack_step and prints every
 * raw output (and the SysTick count of the whole replay) through semihosting.
 *
 * With PIL_TIMED (a run under timing faults) pil_run[k] = 0 marks a step whose computation
 * the board discards (an aborted or skipped overrun): its state is restored, its overflow
 * counts kept, as the simulation does. A timestamp-aware law (SDTRACK_NTI) gets the step's
 * raw timestamps pil_ti[k] first. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

#ifdef SDTRACK_NTI
void sdtrack_set_timestamps_raw(sdtrack_state *s, const sdtrack_raw ti[SDTRACK_NTI])
{
    s->started = (int32_t)ti[0];
}
#endif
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
#ifdef PIL_TIMED
        sdtrack_state saved = law;
#endif
#ifdef SDTRACK_NTI
        sdtrack_set_timestamps_raw(&law, pil_ti[k]);
#endif
        SYST_RVR = 0x00FFFFFFu;
        SYST_CVR = 0u;
        SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
        before = SYST_CVR;
        sdtrack_step(&law, pil_y[k], pil_ref[k], u);
        after = SYST_CVR;
        SYST_CSR = 0u;
        ticks += (before - after) & 0x00FFFFFFu;
#ifdef PIL_TIMED
        if (!pil_run[k]) { /* discarded: the state before it, with its overflow counts */
            memcpy(saved.overflows, law.overflows, sizeof law.overflows);
            law = saved;
        }
#endif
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
