/* Start-up of the float32 PIL program (the predictive law on the M4's FPU): pil_startup.c's
 * vector table, reset handler and fault handlers, with the FPU enabled before newlib's
 * _start runs. At reset the Cortex-M4's coprocessors CP10 and CP11 (the FPU) are off: the
 * first floating-point instruction would raise a usage fault (NOCP). The reset handler
 * copies .data and clears .bss with integer moves only, then calls this file's
 * sd_pil_fpu_start in _start's place, which grants full access to CP10 and CP11 in CPACR
 * and waits for the write to take effect (DSB, ISB) before it starts newlib. */
#define _start sd_pil_fpu_start
#include "pil_startup.c"
#undef _start

extern void _start(void);
void sd_pil_fpu_start(void);

#define CPACR (*(volatile uint32_t *)0xE000ED88u)

void sd_pil_fpu_start(void)
{
    CPACR |= 0xFu << 20; /* CP10 and CP11: full access */
    __asm__ volatile("dsb\n\tisb" : : : "memory");
    _start();
}
