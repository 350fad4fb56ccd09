/* Polled driver of the ARM CMSDK APB UART (UART0 of mps2-an386 at 0x40004000). */
#ifndef PIL_CMSDK_UART_H
#define PIL_CMSDK_UART_H
#include <stdint.h>

void uart_init(void);
void uart_put(uint8_t byte);
uint8_t uart_get(void);
void uart_write(const uint8_t* data, uint32_t n);

#endif
