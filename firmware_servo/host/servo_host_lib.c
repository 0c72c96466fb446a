/* The portable core as a host shared library (driven from Python with ctypes).
 * A board instance owns its TX byte buffer; sch_take_tx() drains it. A separate parser
 * handle exposes the stream parser alone, for differential fuzzing against the Python codec. */
#include <stdlib.h>
#include <string.h>

#include "../core/servo_core.h"

#define TX_CAP 4096u

typedef struct {
    sc_core_t core;
    uint8_t tx[TX_CAP];
    size_t tx_len;
} sch_board_t;

static size_t tx_write(void *ctx, const uint8_t *data, size_t len)
{
    sch_board_t *b = ctx;
    if (b->tx_len + len > TX_CAP)
        return 0;
    memcpy(b->tx + b->tx_len, data, len);
    b->tx_len += len;
    return len;
}

sch_board_t *sch_board_new(void)
{
    sch_board_t *b = calloc(1, sizeof *b);
    if (b)
        sc_core_init(&b->core, NULL, tx_write, b);
    return b;
}

void sch_board_free(sch_board_t *b) { free(b); }

void sch_board_rx(sch_board_t *b, const uint8_t *data, size_t len) { sc_core_rx(&b->core, data, len); }

void sch_board_step(sch_board_t *b, uint16_t adc_raw) { sc_core_step(&b->core, adc_raw); }

uint16_t sch_board_pulse_us(const sch_board_t *b) { return sc_core_pulse_us(&b->core); }

/* Copy up to max pending TX bytes into out; returns the count. */
size_t sch_board_take_tx(sch_board_t *b, uint8_t *out, size_t max)
{
    size_t n = b->tx_len < max ? b->tx_len : max;
    memcpy(out, b->tx, n);
    memmove(b->tx, b->tx + n, b->tx_len - n);
    b->tx_len -= n;
    return n;
}

/* The packed STATE payload (SC_STATE_LEN bytes), decoded on the Python side like telemetry. */
void sch_board_state(const sch_board_t *b, uint8_t *out)
{
    sc_state_t s;
    sc_core_state(&b->core, &s);
    sc_state_pack(&s, out);
}

const char *sch_version(void) { return sc_firmware_version(); }

sc_parser_t *sch_parser_new(void)
{
    sc_parser_t *p = malloc(sizeof *p);
    if (p)
        sc_parser_init(p);
    return p;
}

void sch_parser_free(sc_parser_t *p) { free(p); }

/* Feed one byte. Returns the sc_parse_result_t; for a frame, out[0..3] = version, type, seq,
 * len and out[4..] the payload (out must hold 4 + SC_MAX_PAYLOAD bytes). */
int sch_parser_feed(sc_parser_t *p, uint8_t byte, uint8_t *out)
{
    sc_frame_t f;
    int r = sc_parser_feed(p, byte, &f);
    if (r == SC_PARSE_FRAME || r == SC_PARSE_ERR_VERSION) {
        out[0] = f.version;
        out[1] = f.type;
        out[2] = f.seq;
        out[3] = f.len;
        memcpy(out + 4, f.payload, f.len);
    }
    return r;
}

/* Encode a frame; returns its wire length (with the 0x00) or 0. */
size_t sch_frame_encode(uint8_t type, uint8_t seq, const uint8_t *payload, size_t len,
                        uint8_t *out, size_t out_max)
{
    return sc_frame_encode(type, seq, payload, len, out, out_max);
}
