#include "servo_core.h"

#include <string.h>

#define HARD_MIN_M (SC_SIZE_HARD_MIN_UM * 1e-6f)
#define HARD_SPAN_M ((SC_SIZE_HARD_MAX_UM - SC_SIZE_HARD_MIN_UM) * 1e-6f)
#define AT_TARGET_UM 1000u
#define SENSOR_MARGIN 0.05f /* fraction of the calibrated span tolerated beyond S and L */

static const char version_string[] = FW_VERSION;

const char *sc_firmware_version(void) { return version_string; }

void sc_config_defaults(sc_config_t *c)
{
    c->sigma_ms = SC_DEFAULT_SIGMA_MS;
    c->size_min_um = SC_DEFAULT_SIZE_MIN_UM;
    c->size_max_um = SC_DEFAULT_SIZE_MAX_UM;
    c->rate_max_um_s = SC_DEFAULT_RATE_MAX_UM_S;
    c->adc_at_min = SC_DEFAULT_ADC_AT_MIN;
    c->adc_at_max = SC_DEFAULT_ADC_AT_MAX;
    c->pulse_neutral_us = SC_DEFAULT_PULSE_NEUTRAL_US;
    c->pulse_span_us = SC_DEFAULT_PULSE_SPAN_US;
    c->watchdog_ms = SC_DEFAULT_WATCHDOG_MS;
}

void sc_core_init(sc_core_t *c, const sc_config_t *cfg, sc_write_fn write, void *ctx)
{
    memset(c, 0, sizeof *c);
    if (cfg && sc_config_valid(cfg))
        c->cfg = *cfg;
    else
        sc_config_defaults(&c->cfg);
    sc_parser_init(&c->parser);
    c->write = write;
    c->write_ctx = ctx;
    c->st.pulse_us = c->cfg.pulse_neutral_us;
    c->st.flags = SC_FLAG_WATCHDOG; /* no link yet: hold whatever size we boot at */
}

static uint32_t clamp_u32(uint32_t v, uint32_t lo, uint32_t hi)
{
    return v < lo ? lo : v > hi ? hi : v;
}

static void send(sc_core_t *c, uint8_t type, uint8_t seq, const uint8_t *payload, size_t len)
{
    uint8_t wire[SC_MAX_WIRE];
    size_t n = sc_frame_encode(type, seq, payload, len, wire, sizeof wire);
    if (n == 0 || c->write == NULL || c->write(c->write_ctx, wire, n) != n)
        c->st.tx_dropped++;
}

static void send_error(sc_core_t *c, uint8_t seq, uint8_t code, uint8_t request_type)
{
    uint8_t p[2] = {code, request_type};
    c->st.rx_rejected++;
    send(c, SC_MSG_ERROR, seq, p, sizeof p);
}

static void send_config(sc_core_t *c, uint8_t seq)
{
    uint8_t p[SC_CONFIG_LEN];
    sc_config_pack(&c->cfg, p);
    send(c, SC_MSG_CONFIG, seq, p, sizeof p);
}

static void handle(sc_core_t *c, const sc_frame_t *f)
{
    static const uint8_t expected_len[] = {
        [SC_MSG_PING] = 4, [SC_MSG_SET_TARGET] = 4, [SC_MSG_GET_CONFIG] = 0,
        [SC_MSG_SET_CONFIG] = SC_CONFIG_LEN, [SC_MSG_GET_VERSION] = 0,
    };
    c->st.rx_frames++;
    c->last_rx_tick = c->ticks;
    if (!c->link_ok) { /* resume: keep holding until a new target arrives */
        c->link_ok = true;
        c->st.flags &= (uint8_t)~SC_FLAG_WATCHDOG;
    }
    if (f->type == 0 || f->type > SC_MSG_GET_VERSION) {
        send_error(c, f->seq, SC_ERR_UNKNOWN_TYPE, f->type);
        return;
    }
    if (f->len != expected_len[f->type]) {
        send_error(c, f->seq, SC_ERR_BAD_LENGTH, f->type);
        return;
    }
    switch (f->type) {
    case SC_MSG_PING:
        send(c, SC_MSG_PONG, f->seq, f->payload, 4);
        break;
    case SC_MSG_SET_TARGET: {
        uint32_t t = sc_get_u32(f->payload);
        if (t < c->cfg.size_min_um || t > c->cfg.size_max_um) {
            send_error(c, f->seq, SC_ERR_OUT_OF_RANGE, f->type);
            return;
        }
        c->target_um = t;
        c->st.flags |= SC_FLAG_HAS_TARGET;
        uint8_t ack = f->type;
        send(c, SC_MSG_ACK, f->seq, &ack, 1);
        break;
    }
    case SC_MSG_GET_CONFIG:
        send_config(c, f->seq);
        break;
    case SC_MSG_SET_CONFIG: {
        sc_config_t cfg;
        sc_config_unpack(f->payload, &cfg);
        if (!sc_config_valid(&cfg)) {
            send_error(c, f->seq, SC_ERR_BAD_CONFIG, f->type);
            return;
        }
        c->cfg = cfg;
        c->target_um = clamp_u32(c->target_um, cfg.size_min_um, cfg.size_max_um);
        c->config_dirty = true;
        send_config(c, f->seq);
        break;
    }
    case SC_MSG_GET_VERSION: {
        uint8_t p[SC_MAX_PAYLOAD];
        size_t n = strlen(version_string);
        if (n > SC_MAX_PAYLOAD - 1u)
            n = SC_MAX_PAYLOAD - 1u;
        p[0] = SC_PROTO_VERSION;
        memcpy(p + 1, version_string, n);
        send(c, SC_MSG_VERSION, f->seq, p, n + 1);
        break;
    }
    default:
        break;
    }
}

void sc_core_rx(sc_core_t *c, const uint8_t *data, size_t len)
{
    sc_frame_t f;
    for (size_t i = 0; i < len; i++) {
        switch (sc_parser_feed(&c->parser, data[i], &f)) {
        case SC_PARSE_NONE:
            break;
        case SC_PARSE_FRAME:
            handle(c, &f);
            break;
        case SC_PARSE_ERR_CRC:
            c->st.rx_crc_errors++;
            break;
        case SC_PARSE_ERR_VERSION:
            send_error(c, f.seq, SC_ERR_BAD_VERSION, f.type);
            break;
        default:
            c->st.rx_framing_errors++;
            break;
        }
    }
}

static uint32_t ms_to_ticks(uint32_t ms) { return (ms * SC_LOOP_HZ + 999u) / 1000u; }

static void publish(sc_core_t *c)
{
    uint8_t p[SC_STATE_LEN];
    sc_state_t s;
    sc_core_state(c, &s);
    sc_state_pack(&s, p);
    send(c, SC_MSG_STATE, c->tx_seq++, p, sizeof p);
}

void sc_core_step(sc_core_t *c, uint16_t adc_raw)
{
    const sc_config_t *k = &c->cfg;
    float frac = ((float)adc_raw - (float)k->adc_at_min) / ((float)k->adc_at_max - (float)k->adc_at_min);
    bool fault = frac < -SENSOR_MARGIN || frac > 1.0f + SENSOR_MARGIN;
    float size_m = HARD_MIN_M + frac * HARD_SPAN_M;
    uint32_t size_um = size_m <= 0.0f ? 0u : (uint32_t)(size_m * 1e6f + 0.5f);
    uint8_t flags = c->st.flags & (uint8_t)(SC_FLAG_WATCHDOG | SC_FLAG_HAS_TARGET);

    c->ticks++;
    c->st.adc_raw = adc_raw;
    c->st.size_um = size_um;
    c->size_m = size_m;
    if (!c->started && !fault) { /* first measurement: hold the size we boot at */
        c->started = true;
        c->target_um = clamp_u32(size_um, k->size_min_um, k->size_max_um);
    }
    if (c->link_ok && c->ticks - c->last_rx_tick > ms_to_ticks(k->watchdog_ms)) {
        c->link_ok = false;
        c->st.watchdog_trips++;
        flags |= SC_FLAG_WATCHDOG;
        if (!fault) /* hold where we are now; never open the ring on our own */
            c->target_um = clamp_u32(size_um, k->size_min_um, k->size_max_um);
    }

    float cmd = 0.0f;
    if (fault || !c->started) {
        flags |= SC_FLAG_SENSOR_FAULT;
    } else {
        float err_m = ((float)c->target_um - (float)size_um) * 1e-6f;
        float rate_m_s = err_m / ((float)k->sigma_ms * 1e-3f); /* Omega = (L_ref - L) / sigma */
        cmd = rate_m_s / ((float)k->rate_max_um_s * 1e-6f);
        if (cmd > 1.0f || cmd < -1.0f) {
            cmd = cmd > 0.0f ? 1.0f : -1.0f;
            flags |= SC_FLAG_SATURATED;
        }
        if ((flags & SC_FLAG_WATCHDOG) && cmd > 0.0f) /* holding: may contract, never opens */
            cmd = 0.0f;
        uint32_t dist = c->target_um > size_um ? c->target_um - size_um : size_um - c->target_um;
        if (dist <= AT_TARGET_UM)
            flags |= SC_FLAG_AT_TARGET;
    }
    float cmd_permille = cmd * 1000.0f;
    float pulse_off = cmd * (float)k->pulse_span_us;
    c->st.servo_cmd_permille = (int16_t)(cmd_permille + (cmd_permille >= 0.0f ? 0.5f : -0.5f));
    /* + cmd expands the ring = unwinds the cord = pulse below neutral */
    c->st.pulse_us = (uint16_t)((int32_t)k->pulse_neutral_us
                                - (int32_t)(pulse_off + (pulse_off >= 0.0f ? 0.5f : -0.5f)));
    c->st.flags = flags;
    if (c->ticks % SC_TELEMETRY_DIVIDER == 0)
        publish(c);
}

void sc_core_note_overrun(sc_core_t *c) { c->st.loop_overruns++; }

uint16_t sc_core_pulse_us(const sc_core_t *c) { return c->st.pulse_us; }

void sc_core_state(const sc_core_t *c, sc_state_t *out)
{
    *out = c->st;
    out->target_um = c->target_um;
    out->uptime_ms = c->ticks / SC_LOOP_HZ * 1000u + (c->ticks % SC_LOOP_HZ) * 1000u / SC_LOOP_HZ;
}
