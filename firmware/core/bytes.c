/* CRC-16/CCITT-FALSE; see bytes.h. */
#include "bytes.h"

uint16_t crc16_update(uint16_t crc, uint8_t byte)
{
    crc ^= (uint16_t)((uint16_t)byte << 8);
    for (uint8_t bit = 0; bit < 8u; bit++)
        crc = (crc & 0x8000u) ? (uint16_t)((uint16_t)(crc << 1) ^ 0x1021u) : (uint16_t)(crc << 1);
    return crc;
}

uint16_t crc16(const uint8_t *data, uint16_t n)
{
    uint16_t crc = CRC16_INIT;
    while (n--)
        crc = crc16_update(crc, *data++);
    return crc;
}
