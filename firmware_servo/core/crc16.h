/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor). */
#ifndef SC_CRC16_H
#define SC_CRC16_H
#include <stddef.h>
#include <stdint.h>

uint16_t sc_crc16(const uint8_t *data, size_t len);

#endif
