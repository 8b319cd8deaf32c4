/* Little-endian fields and the one CRC of every checked byte stream (line, upload, schedule
 * image, EEPROM records). Hardware-free. */
#ifndef CORE_BYTES_H
#define CORE_BYTES_H

#include <stdint.h>

static inline uint16_t rd16(const uint8_t *b)
{
    return (uint16_t)(b[0] | (uint16_t)((uint16_t)b[1] << 8));
}

static inline uint32_t rd32(const uint8_t *b)
{
    return (uint32_t)rd16(b) | ((uint32_t)rd16(b + 2) << 16);
}

static inline void wr16(uint8_t *b, uint16_t v)
{
    b[0] = (uint8_t)v;
    b[1] = (uint8_t)(v >> 8);
}

/* CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final xor
 * (Python: binascii.crc_hqx(data, 0xFFFF)). */
enum { CRC16_INIT = 0xFFFF };
uint16_t crc16_update(uint16_t crc, uint8_t byte);
uint16_t crc16(const uint8_t *data, uint16_t n);

#endif
