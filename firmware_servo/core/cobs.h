/* Consistent Overhead Byte Stuffing: the encoded form contains no 0x00, which delimits frames. */
#ifndef SC_COBS_H
#define SC_COBS_H
#include <stddef.h>
#include <stdint.h>

/* Encode len bytes; returns the encoded length (no delimiter), or 0 if out_max is too small. */
size_t sc_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_max);
/* Decode len bytes (no delimiter, no zeros); returns the decoded length or -1 if malformed
 * or if the result does not fit in out_max. */
int sc_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_max);

#endif
