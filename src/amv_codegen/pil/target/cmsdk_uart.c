/* Polled driver of the ARM CMSDK APB UART (ARM DDI 0479, "APB UART"): UART0 of mps2-an386.
 * Registers: DATA (+0x00), STATE (+0x04: bit 0 TX buffer full, bit 1 RX buffer full),
 * CTRL (+0x08: bit 0 TX enable, bit 1 RX enable, bit 3 RX interrupt enable), INTSTATUS/INTCLEAR
 * (+0x0C, bit 1 RX), BAUDDIV (+0x10, >= 16).  QEMU moves the bytes to the -serial chardev without
 * baud-rate timing and holds incoming bytes back while the RX buffer is full, so none is lost.
 * Waiting for a byte sleeps in WFI, woken by the RX interrupt (pending in the NVIC with PRIMASK set:
 * no handler runs), so the emulator's CPU thread idles instead of spinning on the status register,
 * which leaves the host's cores to the emulator's I/O and the simulator. */
#include "cmsdk_uart.h"

#define UART0_BASE 0x40004000u
#define UART_DATA (*(volatile uint32_t*)(UART0_BASE + 0x00u))
#define UART_STATE (*(volatile uint32_t*)(UART0_BASE + 0x04u))
#define UART_CTRL (*(volatile uint32_t*)(UART0_BASE + 0x08u))
#define UART_INTCLEAR (*(volatile uint32_t*)(UART0_BASE + 0x0Cu))
#define UART_BAUDDIV (*(volatile uint32_t*)(UART0_BASE + 0x10u))
#define NVIC_ISER0 (*(volatile uint32_t*)0xE000E100u)
#define NVIC_ICPR0 (*(volatile uint32_t*)0xE000E280u)
#define STATE_TX_FULL 0x1u
#define STATE_RX_FULL 0x2u

void uart_init(void)
{
    UART_BAUDDIV = 16u; /* the smallest divisor the UART accepts (25 MHz / 16) */
    UART_CTRL = 0xBu;   /* TX and RX enabled, RX interrupt (a WFI wake-up only) */
    __asm__ volatile("cpsid i" ::: "memory"); /* PRIMASK: pending interrupts wake WFI, no handler runs */
    NVIC_ICPR0 = 0xFFFFFFFFu;
    NVIC_ISER0 = 0xFFFFFFFFu; /* whichever line the board wires UART0 RX to (an386: IRQ 0) */
}

void uart_put(uint8_t byte)
{
    while (UART_STATE & STATE_TX_FULL) {
    }
    UART_DATA = byte;
}

uint8_t uart_get(void)
{
    while (!(UART_STATE & STATE_RX_FULL)) __asm__ volatile("wfi" ::: "memory");
    /* the interrupt cleared before the byte is taken: a byte arriving after the read pends it again */
    UART_INTCLEAR = STATE_RX_FULL;
    NVIC_ICPR0 = 0xFFFFFFFFu;
    return (uint8_t)UART_DATA;
}

void uart_write(const uint8_t* data, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; ++i) uart_put(data[i]);
}
