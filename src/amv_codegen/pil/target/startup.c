/* Cortex-M4F startup of the processor-in-the-loop program (qemu-system-arm -M mps2-an386):
 * vector table, FPU enable, .data/.bss initialisation, main().  No semihosting: the program
 * talks to the host only over UART0 (cmsdk_uart.c).  A fault or a return from main parks
 * the core in a loop; the host notices the silence by its reply timeout. */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);

void Default_Handler(void)
{
    for (;;) {
        __asm__ volatile("wfi");
    }
}

void Reset_Handler(void)
{
    uint32_t *src, *dst;
    /* CPACR: full access to CP10/CP11 (the FPU) before any floating-point instruction */
    *(volatile uint32_t*)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (src = &_sidata, dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    (void)main();
    Default_Handler();
}

typedef void (*vector)(void);
__attribute__((section(".vectors"), used)) const vector vectors[16] = {
    (vector)(uintptr_t)&_estack, Reset_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler, Default_Handler, 0, Default_Handler,
    Default_Handler,
};
