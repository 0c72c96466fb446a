#include "proto.h"

#include <string.h>

#include "cobs.h"
#include "crc16.h"

void sc_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

void sc_put_u32(uint8_t *p, uint32_t v)
{
    sc_put_u16(p, (uint16_t)v);
    sc_put_u16(p + 2, (uint16_t)(v >> 16));
}

uint16_t sc_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | ((uint16_t)p[1] << 8)); }

uint32_t sc_get_u32(const uint8_t *p)
{
    return (uint32_t)sc_get_u16(p) | ((uint32_t)sc_get_u16(p + 2) << 16);
}

void sc_parser_init(sc_parser_t *p) { memset(p, 0, sizeof *p); }

static sc_parse_result_t decode(const uint8_t *enc, size_t n, sc_frame_t *out)
{
    uint8_t raw[SC_MAX_DECODED];
    int len = sc_cobs_decode(enc, n, raw, sizeof raw);
    if (len < 0)
        return SC_PARSE_ERR_COBS;
    if ((size_t)len < SC_FRAME_OVERHEAD)
        return SC_PARSE_ERR_SHORT;
    size_t body = (size_t)len - 2u;
    if (sc_crc16(raw, body) != sc_get_u16(raw + body))
        return SC_PARSE_ERR_CRC;
    out->version = raw[0];
    out->type = raw[1];
    out->seq = raw[2];
    out->len = (uint8_t)(body - 3u);
    memcpy(out->payload, raw + 3, out->len);
    return raw[0] == SC_PROTO_VERSION ? SC_PARSE_FRAME : SC_PARSE_ERR_VERSION;
}

sc_parse_result_t sc_parser_feed(sc_parser_t *p, uint8_t byte, sc_frame_t *out)
{
    if (byte == 0) {
        size_t n = p->n;
        bool was_discarding = p->discarding;
        p->n = 0;
        p->discarding = false;
        if (was_discarding || n == 0)
            return SC_PARSE_NONE;
        return decode(p->buf, n, out);
    }
    if (p->discarding)
        return SC_PARSE_NONE;
    if (p->n >= SC_MAX_ENCODED) {
        p->n = 0;
        p->discarding = true;
        return SC_PARSE_ERR_OVERFLOW;
    }
    p->buf[p->n++] = byte;
    return SC_PARSE_NONE;
}

size_t sc_frame_encode(uint8_t type, uint8_t seq, const uint8_t *payload, size_t len,
                       uint8_t *out, size_t out_max)
{
    uint8_t raw[SC_MAX_DECODED];
    if (len > SC_MAX_PAYLOAD)
        return 0;
    raw[0] = SC_PROTO_VERSION;
    raw[1] = type;
    raw[2] = seq;
    if (len)
        memcpy(raw + 3, payload, len);
    sc_put_u16(raw + 3 + len, sc_crc16(raw, 3 + len));
    size_t n = sc_cobs_encode(raw, len + SC_FRAME_OVERHEAD, out, out_max);
    if (n == 0 || n >= out_max)
        return 0;
    out[n] = 0;
    return n + 1;
}

void sc_config_pack(const sc_config_t *c, uint8_t *o)
{
    sc_put_u16(o + 0, c->sigma_ms);
    sc_put_u32(o + 2, c->size_min_um);
    sc_put_u32(o + 6, c->size_max_um);
    sc_put_u32(o + 10, c->rate_max_um_s);
    sc_put_u16(o + 14, c->adc_at_min);
    sc_put_u16(o + 16, c->adc_at_max);
    sc_put_u16(o + 18, c->pulse_neutral_us);
    sc_put_u16(o + 20, c->pulse_span_us);
    sc_put_u16(o + 22, c->watchdog_ms);
}

void sc_config_unpack(const uint8_t *i, sc_config_t *c)
{
    c->sigma_ms = sc_get_u16(i + 0);
    c->size_min_um = sc_get_u32(i + 2);
    c->size_max_um = sc_get_u32(i + 6);
    c->rate_max_um_s = sc_get_u32(i + 10);
    c->adc_at_min = sc_get_u16(i + 14);
    c->adc_at_max = sc_get_u16(i + 16);
    c->pulse_neutral_us = sc_get_u16(i + 18);
    c->pulse_span_us = sc_get_u16(i + 20);
    c->watchdog_ms = sc_get_u16(i + 22);
}

bool sc_config_valid(const sc_config_t *c)
{
    int32_t adc_span = (int32_t)c->adc_at_max - (int32_t)c->adc_at_min;
    return c->sigma_ms >= 10 && c->sigma_ms <= 5000
        && c->size_min_um >= SC_SIZE_HARD_MIN_UM && c->size_max_um <= SC_SIZE_HARD_MAX_UM
        && c->size_min_um < c->size_max_um
        && c->rate_max_um_s >= 1000u && c->rate_max_um_s <= 2000000u
        && c->adc_at_min <= 1023 && c->adc_at_max <= 1023
        && (adc_span >= 100 || adc_span <= -100)
        && c->pulse_span_us >= 100 && c->pulse_span_us <= 1000
        && c->pulse_neutral_us >= 500u + c->pulse_span_us
        && c->pulse_neutral_us + c->pulse_span_us <= 2500u
        && c->watchdog_ms >= 50 && c->watchdog_ms <= 5000;
}

void sc_state_pack(const sc_state_t *s, uint8_t *o)
{
    sc_put_u32(o + 0, s->size_um);
    sc_put_u32(o + 4, s->target_um);
    sc_put_u16(o + 8, (uint16_t)s->servo_cmd_permille);
    sc_put_u16(o + 10, s->pulse_us);
    sc_put_u16(o + 12, s->adc_raw);
    o[14] = s->flags;
    sc_put_u16(o + 15, s->rx_frames);
    sc_put_u16(o + 17, s->rx_crc_errors);
    sc_put_u16(o + 19, s->rx_framing_errors);
    sc_put_u16(o + 21, s->rx_rejected);
    sc_put_u16(o + 23, s->watchdog_trips);
    sc_put_u16(o + 25, s->loop_overruns);
    sc_put_u16(o + 27, s->tx_dropped);
    sc_put_u32(o + 29, s->uptime_ms);
}

void sc_state_unpack(const uint8_t *i, sc_state_t *s)
{
    s->size_um = sc_get_u32(i + 0);
    s->target_um = sc_get_u32(i + 4);
    s->servo_cmd_permille = (int16_t)sc_get_u16(i + 8);
    s->pulse_us = sc_get_u16(i + 10);
    s->adc_raw = sc_get_u16(i + 12);
    s->flags = i[14];
    s->rx_frames = sc_get_u16(i + 15);
    s->rx_crc_errors = sc_get_u16(i + 17);
    s->rx_framing_errors = sc_get_u16(i + 19);
    s->rx_rejected = sc_get_u16(i + 21);
    s->watchdog_trips = sc_get_u16(i + 23);
    s->loop_overruns = sc_get_u16(i + 25);
    s->tx_dropped = sc_get_u16(i + 27);
    s->uptime_ms = sc_get_u32(i + 29);
}
