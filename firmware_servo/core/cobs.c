#include "cobs.h"

size_t sc_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_max)
{
    if (out_max < len + len / 254u + 1u) /* worst-case size */
        return 0;
    size_t o = 1, code_pos = 0;
    uint8_t code = 1;
    for (size_t i = 0; i < len; i++) {
        if (in[i] != 0) {
            out[o++] = in[i];
            code++;
        }
        if (in[i] == 0 || (code == 0xFF && i + 1 < len)) {
            out[code_pos] = code;
            code_pos = o++;
            code = 1;
        }
    }
    out[code_pos] = code;
    return o;
}

int sc_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_max)
{
    size_t i = 0, o = 0;
    while (i < len) {
        uint8_t code = in[i++];
        if (code == 0 || i + code - 1u > len)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (in[i] == 0 || o >= out_max)
                return -1;
            out[o++] = in[i++];
        }
        if (code != 0xFF && i < len) {
            if (o >= out_max)
                return -1;
            out[o++] = 0;
        }
    }
    return (int)o;
}
