/* Constant-data access for the hardware-free core: flash (PROGMEM) on AVR, plain memory on
 * the host, so the same core code is tested exhaustively on the host. */
#ifndef CORE_PROGMEM_H
#define CORE_PROGMEM_H

#include <stdint.h>

#if defined(__AVR__)
#include <avr/pgmspace.h>
#define CORE_CONST_DATA PROGMEM
#define CORE_READ_U8(addr) pgm_read_byte(addr)
#define CORE_READ_U16(addr) pgm_read_word(addr)
#define CORE_READ_U32(addr) pgm_read_dword(addr)
#else
#define CORE_CONST_DATA
#define CORE_READ_U8(addr) (*(const uint8_t *)(addr))
#define CORE_READ_U16(addr) (*(const uint16_t *)(addr))
#define CORE_READ_U32(addr) (*(const uint32_t *)(addr))
#endif

#endif
