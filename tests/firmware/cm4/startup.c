/* Minimal Cortex-M4F startup and semihosting for the bare-metal test program
 * (qemu-system-arm -M mps2-an386 -semihosting): vector table, FPU enable,
 * .data/.bss init, main(), then SYS_EXIT with main's status. */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);

int semihost_call(int op, const void* arg)
{
    register int r0 __asm__("r0") = op;
    register const void* r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xAB" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}

void semihost_write0(const char* s) { (void)semihost_call(0x04, s); } /* SYS_WRITE0 */

void semihost_exit(int status)
{
    /* SYS_EXIT, ADP_Stopped_ApplicationExit (0x20026) = exit 0, else ADP_Stopped_RunTimeErrorUnknown */
    (void)semihost_call(0x18, (const void*)(uintptr_t)(status == 0 ? 0x20026 : 0x20023));
    for (;;) {
    }
}

void Default_Handler(void)
{
    semihost_write0("FAULT\n");
    semihost_exit(3);
}

void Reset_Handler(void)
{
    uint32_t *src, *dst;
    /* CPACR: full access to CP10/CP11 (the FPU) before any floating-point instruction */
    *(volatile uint32_t*)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb\n\tisb" ::: "memory");
    for (src = &_sidata, dst = &_sdata; dst < &_edata;) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    semihost_exit(main());
}

typedef void (*vector)(void);
__attribute__((section(".vectors"), used)) const vector vectors[16] = {
    (vector)(uintptr_t)&_estack, Reset_Handler, Default_Handler, Default_Handler, Default_Handler,
    Default_Handler, Default_Handler, 0, 0, 0, 0, Default_Handler, Default_Handler, 0, Default_Handler,
    Default_Handler,
};
