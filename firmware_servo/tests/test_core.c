/* Unit tests of the portable core (host gcc, ASan + UBSan). Exit status 0 = all passed. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "../core/cobs.h"
#include "../core/crc16.h"
#include "../core/proto.h"
#include "../core/servo_core.h"
#include "test_vectors.h"

static int failures, checks;
#define CHECK(cond, ...)                                                                      \
    do {                                                                                      \
        checks++;                                                                             \
        if (!(cond)) {                                                                        \
            failures++;                                                                       \
            fprintf(stderr, "%s:%d: FAILED %s: ", __FILE__, __LINE__, #cond);                \
            fprintf(stderr, __VA_ARGS__);                                                     \
            fputc('\n', stderr);                                                              \
        }                                                                                     \
    } while (0)
#define N(a) (sizeof(a) / sizeof((a)[0]))

/* ---- shared vectors ---------------------------------------------------------------------- */

static long field_of(const char *message, const uint8_t *payload, const char *name, int *found)
{
    *found = 1;
    if (!strcmp(message, "State")) {
        sc_state_t s;
        sc_state_unpack(payload, &s);
#define F(x) if (!strcmp(name, #x)) return (long)s.x;
        F(size_um) F(target_um) F(servo_cmd_permille) F(pulse_us) F(adc_raw) F(flags) F(rx_frames)
        F(rx_crc_errors) F(rx_framing_errors) F(rx_rejected) F(watchdog_trips) F(loop_overruns)
        F(tx_dropped) F(uptime_ms)
#undef F
    } else if (!strcmp(message, "BoardConfig") || !strcmp(message, "SetConfig")) {
        sc_config_t c;
        sc_config_unpack(payload, &c);
#define F(x) if (!strcmp(name, #x)) return (long)c.x;
        F(sigma_ms) F(size_min_um) F(size_max_um) F(rate_max_um_s) F(adc_at_min) F(adc_at_max)
        F(pulse_neutral_us) F(pulse_span_us) F(watchdog_ms)
#undef F
    } else if (!strcmp(message, "Ping") || !strcmp(message, "Pong") || !strcmp(message, "SetTarget")) {
        return (long)sc_get_u32(payload);
    } else if (!strcmp(message, "Ack")) {
        return payload[0];
    } else if (!strcmp(message, "ErrorReply")) {
        return !strcmp(name, "code") ? payload[0] : payload[1];
    } else if (!strcmp(message, "Version")) {
        return payload[0];
    }
    *found = 0;
    return 0;
}

static void test_vectors(void)
{
    for (size_t i = 0; i < N(tv_crcs); i++)
        CHECK(sc_crc16(tv_crcs[i].data, tv_crcs[i].len) == tv_crcs[i].crc, "crc vector %zu", i);
    for (size_t i = 0; i < N(tv_cobs); i++) {
        uint8_t buf[300];
        size_t n = sc_cobs_encode(tv_cobs[i].dec, tv_cobs[i].dec_len, buf, sizeof buf);
        CHECK(n == tv_cobs[i].enc_len && !memcmp(buf, tv_cobs[i].enc, n), "cobs encode %zu", i);
        int m = sc_cobs_decode(tv_cobs[i].enc, tv_cobs[i].enc_len, buf, sizeof buf);
        CHECK(m == (int)tv_cobs[i].dec_len && !memcmp(buf, tv_cobs[i].dec, (size_t)m), "cobs decode %zu", i);
    }
    for (size_t i = 0; i < N(tv_frames); i++) {
        const tv_frame_t *v = &tv_frames[i];
        uint8_t wire[SC_MAX_WIRE];
        size_t n = sc_frame_encode((uint8_t)v->type, (uint8_t)v->seq, v->payload, v->payload_len, wire, sizeof wire);
        CHECK(n == v->wire_len && !memcmp(wire, v->wire, n), "encode %s", v->name);
        sc_parser_t p;
        sc_frame_t f;
        sc_parser_init(&p);
        int r = SC_PARSE_NONE;
        for (size_t k = 0; k < v->wire_len; k++)
            r = sc_parser_feed(&p, v->wire[k], &f);
        CHECK(r == SC_PARSE_FRAME && f.type == v->type && f.seq == v->seq && f.len == v->payload_len
              && !memcmp(f.payload, v->payload, f.len), "decode %s", v->name);
        for (size_t k = 0; k < v->n_fields; k++) {
            int found;
            long got = field_of(v->message, v->payload, v->fields[k].name, &found);
            CHECK(found && got == v->fields[k].value, "%s.%s = %ld, expected %ld", v->name,
                  v->fields[k].name, got, v->fields[k].value);
        }
        if (!strcmp(v->message, "State")) {
            sc_state_t s;
            uint8_t again[SC_STATE_LEN];
            sc_state_unpack(v->payload, &s);
            sc_state_pack(&s, again);
            CHECK(v->payload_len == SC_STATE_LEN && !memcmp(again, v->payload, SC_STATE_LEN), "state repack");
        }
        if (!strcmp(v->message, "BoardConfig") || !strcmp(v->message, "SetConfig")) {
            sc_config_t c;
            uint8_t again[SC_CONFIG_LEN];
            sc_config_unpack(v->payload, &c);
            sc_config_pack(&c, again);
            CHECK(v->payload_len == SC_CONFIG_LEN && !memcmp(again, v->payload, SC_CONFIG_LEN), "config repack");
        }
    }
    for (size_t i = 0; i < N(tv_streams); i++) {
        const tv_stream_t *v = &tv_streams[i];
        sc_parser_t p;
        sc_frame_t f;
        size_t got = 0;
        sc_parser_init(&p);
        for (size_t k = 0; k < v->wire_len; k++) {
            int r = sc_parser_feed(&p, v->wire[k], &f);
            if (r == SC_PARSE_NONE)
                continue;
            CHECK(got < v->n_events, "stream %s: unexpected extra event %d", v->name, r);
            if (got >= v->n_events)
                break;
            const tv_event_t *e = &v->events[got++];
            CHECK(r == e->result, "stream %s event %zu: %d, expected %d", v->name, got, r, e->result);
            if (e->frame_index >= 0 && r == SC_PARSE_FRAME)
                CHECK(f.type == tv_frames[e->frame_index].type && f.seq == tv_frames[e->frame_index].seq,
                      "stream %s: wrong frame", v->name);
            if (r == SC_PARSE_ERR_VERSION)
                CHECK(f.type == e->type && f.seq == e->seq, "stream %s: version frame header", v->name);
        }
        CHECK(got == v->n_events, "stream %s: %zu events, expected %zu", v->name, got, v->n_events);
    }
}

/* ---- board behaviour --------------------------------------------------------------------- */

typedef struct {
    uint8_t buf[8192];
    size_t len;
    int refuse;
} sink_t;

static size_t sink_write(void *ctx, const uint8_t *d, size_t n)
{
    sink_t *s = ctx;
    if (s->refuse || s->len + n > sizeof s->buf)
        return 0;
    memcpy(s->buf + s->len, d, n);
    s->len += n;
    return n;
}

/* Parse what the board sent; return the last frame of the given type (or -1 if none). */
static int last_of(sink_t *s, uint8_t type, sc_frame_t *out)
{
    sc_parser_t p;
    sc_frame_t f;
    int found = -1;
    sc_parser_init(&p);
    for (size_t i = 0; i < s->len; i++)
        if (sc_parser_feed(&p, s->buf[i], &f) == SC_PARSE_FRAME && f.type == type) {
            *out = f;
            found = 1;
        }
    return found;
}

static void send_msg(sc_core_t *c, uint8_t type, uint8_t seq, const uint8_t *payload, size_t len)
{
    uint8_t wire[SC_MAX_WIRE];
    size_t n = sc_frame_encode(type, seq, payload, len, wire, sizeof wire);
    sc_core_rx(c, wire, n);
}

static void set_target(sc_core_t *c, uint8_t seq, uint32_t um)
{
    uint8_t p[4];
    sc_put_u32(p, um);
    send_msg(c, SC_MSG_SET_TARGET, seq, p, 4);
}

static uint16_t adc_for_um(uint32_t um)
{
    return (uint16_t)(SC_DEFAULT_ADC_AT_MIN + (double)(um - SC_SIZE_HARD_MIN_UM)
                      * (SC_DEFAULT_ADC_AT_MAX - SC_DEFAULT_ADC_AT_MIN) / 130000.0 + 0.5);
}

static void test_boot_holds_and_target_commands(void)
{
    sink_t s = {0};
    sc_core_t c;
    sc_frame_t f;
    sc_state_t st;
    sc_core_init(&c, NULL, sink_write, &s);
    sc_core_step(&c, SC_DEFAULT_ADC_AT_MAX);
    sc_core_state(&c, &st);
    CHECK(st.target_um == 414000 && st.size_um == 414000, "boot target %u size %u", st.target_um, st.size_um);
    CHECK(st.flags & SC_FLAG_WATCHDOG, "no link at boot");
    CHECK(sc_core_pulse_us(&c) == 1500, "pulse %u", sc_core_pulse_us(&c));

    set_target(&c, 7, 300000);
    CHECK(last_of(&s, SC_MSG_ACK, &f) > 0 && f.seq == 7 && f.payload[0] == SC_MSG_SET_TARGET, "ack");
    sc_core_step(&c, SC_DEFAULT_ADC_AT_MAX);
    sc_core_state(&c, &st);
    CHECK(st.target_um == 300000 && !(st.flags & SC_FLAG_WATCHDOG) && (st.flags & SC_FLAG_SATURATED),
          "target %u flags %x", st.target_um, st.flags);
    CHECK(sc_core_pulse_us(&c) == 2000 && st.servo_cmd_permille == -1000, "full wind: pulse %u", sc_core_pulse_us(&c));

    /* linear region: 1 mm error, sigma 150 ms, 80.6 mm/s -> 8.27 % of full speed, contracting */
    uint32_t size = 300000 + 1000;
    uint16_t adc = adc_for_um(size);
    sc_core_step(&c, adc);
    sc_core_state(&c, &st);
    double expect = ((double)300000 - st.size_um) / 0.150 / 80600.0 * 1000.0;
    CHECK(abs(st.servo_cmd_permille - (int)(expect > 0 ? expect + 0.5 : expect - 0.5)) <= 1,
          "P law: cmd %d expected %.1f", st.servo_cmd_permille, expect);
    CHECK(!(st.flags & SC_FLAG_SATURATED), "not saturated");

    s.len = 0;
    set_target(&c, 8, 500000);
    CHECK(last_of(&s, SC_MSG_ERROR, &f) > 0 && f.seq == 8 && f.payload[0] == SC_ERR_OUT_OF_RANGE,
          "out of range rejected");
    set_target(&c, 9, 283999);
    sc_core_state(&c, &st);
    CHECK(st.target_um == 300000 && st.rx_rejected == 2, "target unchanged %u", st.target_um);
}

static void test_watchdog_holds_and_resumes(void)
{
    sink_t s = {0};
    sc_core_t c;
    sc_state_t st;
    sc_core_init(&c, NULL, sink_write, &s);
    sc_core_step(&c, SC_DEFAULT_ADC_AT_MAX);
    set_target(&c, 1, 300000);
    uint16_t adc = adc_for_um(380000);
    for (int i = 0; i < 100; i++) /* 250 ms: still fine */
        sc_core_step(&c, adc);
    sc_core_state(&c, &st);
    CHECK(!(st.flags & SC_FLAG_WATCHDOG) && st.target_um == 300000, "before 250 ms");
    sc_core_step(&c, adc);
    sc_core_state(&c, &st);
    CHECK((st.flags & SC_FLAG_WATCHDOG) && st.watchdog_trips == 1, "tripped");
    CHECK(abs((int)st.target_um - (int)st.size_um) <= 0 && st.target_um > 370000, "holds %u", st.target_um);
    CHECK(sc_core_pulse_us(&c) == 1500, "hold at the current size: pulse %u", sc_core_pulse_us(&c));
    uint32_t held = st.target_um;
    sc_core_step(&c, adc_for_um(held - 2000)); /* below the hold: no expansion while holding */
    sc_core_state(&c, &st);
    CHECK(sc_core_pulse_us(&c) == 1500 && st.servo_cmd_permille == 0, "never opens: pulse %u", sc_core_pulse_us(&c));
    sc_core_step(&c, adc_for_um(held + 2000)); /* above the hold: contracts back to it */
    CHECK(sc_core_pulse_us(&c) > 1500, "contracts to the hold: pulse %u", sc_core_pulse_us(&c));
    sc_core_step(&c, adc);
    uint8_t tok[4] = {1, 2, 3, 4};
    send_msg(&c, SC_MSG_PING, 2, tok, 4);
    sc_core_step(&c, adc);
    sc_core_state(&c, &st);
    CHECK(!(st.flags & SC_FLAG_WATCHDOG) && st.target_um == st.size_um, "resumed, still holding");
    set_target(&c, 3, 300000);
    sc_core_step(&c, adc);
    sc_core_state(&c, &st);
    CHECK(st.target_um == 300000 && st.watchdog_trips == 1, "follows new targets");
}

static void test_rejections_and_counters(void)
{
    sink_t s = {0};
    sc_core_t c;
    sc_state_t st;
    sc_frame_t f;
    sc_core_init(&c, NULL, sink_write, &s);
    sc_core_step(&c, SC_DEFAULT_ADC_AT_MAX);
    uint8_t wire[SC_MAX_WIRE], p[4];
    sc_put_u32(p, 300000);
    size_t n = sc_frame_encode(SC_MSG_SET_TARGET, 1, p, 4, wire, sizeof wire);
    wire[3] ^= 0x40; /* corrupt the payload */
    sc_core_rx(&c, wire, n);
    sc_core_rx(&c, (const uint8_t *)"\x05\x11\x00", 3);            /* bad COBS */
    sc_core_rx(&c, wire, 5);                                         /* truncated ...  */
    sc_core_rx(&c, (const uint8_t *)"\x00", 1);                     /* ... then a delimiter */
    sc_core_state(&c, &st);
    CHECK(st.target_um == 414000 && st.rx_crc_errors + st.rx_framing_errors == 3 && st.rx_frames == 0,
          "crc %u framing %u frames %u", st.rx_crc_errors, st.rx_framing_errors, st.rx_frames);
    CHECK(st.flags & SC_FLAG_WATCHDOG, "invalid frames do not feed the watchdog");

    s.len = 0;
    send_msg(&c, 0x42, 2, NULL, 0);
    CHECK(last_of(&s, SC_MSG_ERROR, &f) > 0 && f.payload[0] == SC_ERR_UNKNOWN_TYPE && f.payload[1] == 0x42, "unknown type");
    send_msg(&c, SC_MSG_SET_TARGET, 3, p, 3);
    CHECK(last_of(&s, SC_MSG_ERROR, &f) > 0 && f.payload[0] == SC_ERR_BAD_LENGTH && f.seq == 3, "bad length");

    sc_config_t cfg;
    uint8_t cp[SC_CONFIG_LEN];
    sc_config_defaults(&cfg);
    cfg.sigma_ms = 5; /* invalid */
    sc_config_pack(&cfg, cp);
    send_msg(&c, SC_MSG_SET_CONFIG, 4, cp, sizeof cp);
    CHECK(last_of(&s, SC_MSG_ERROR, &f) > 0 && f.payload[0] == SC_ERR_BAD_CONFIG && f.seq == 4, "bad config");
    CHECK(c.cfg.sigma_ms == 150 && !c.config_dirty, "config unchanged");
    cfg.sigma_ms = 300;
    cfg.size_min_um = 300000;
    sc_config_pack(&cfg, cp);
    send_msg(&c, SC_MSG_SET_CONFIG, 5, cp, sizeof cp);
    CHECK(last_of(&s, SC_MSG_CONFIG, &f) > 0 && f.seq == 5 && !memcmp(f.payload, cp, sizeof cp), "config echo");
    CHECK(c.cfg.sigma_ms == 300 && c.config_dirty, "config applied");
    set_target(&c, 6, 290000);
    CHECK(last_of(&s, SC_MSG_ERROR, &f) > 0 && f.seq == 6 && f.payload[0] == SC_ERR_OUT_OF_RANGE, "narrowed range");

    send_msg(&c, SC_MSG_GET_VERSION, 7, NULL, 0);
    CHECK(last_of(&s, SC_MSG_VERSION, &f) > 0 && f.payload[0] == SC_PROTO_VERSION
          && f.len == 1 + strlen(FW_VERSION) && !memcmp(f.payload + 1, FW_VERSION, f.len - 1u), "version");

    s.len = 0;
    for (int i = 0; i < 16; i++)
        sc_core_step(&c, SC_DEFAULT_ADC_AT_MAX);
    CHECK(last_of(&s, SC_MSG_STATE, &f) > 0 && f.len == SC_STATE_LEN, "telemetry");
    s.refuse = 1;
    for (int i = 0; i < 8; i++)
        sc_core_step(&c, SC_DEFAULT_ADC_AT_MAX);
    sc_core_state(&c, &st);
    CHECK(st.tx_dropped == 1, "a full TX buffer drops whole frames: %u", st.tx_dropped);

    sc_core_step(&c, 0); /* pot disconnected */
    sc_core_state(&c, &st);
    CHECK((st.flags & SC_FLAG_SENSOR_FAULT) && sc_core_pulse_us(&c) == 1500, "sensor fault stops the servo");
}

/* ---- fuzz: random and mutated frames never crash and never move the target out of range ------ */

static uint32_t rng = 12345;
static uint32_t rnd(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 17;
    rng ^= rng << 5;
    return rng;
}

static void test_fuzz(long iterations)
{
    sink_t s = {0};
    sc_core_t c;
    sc_state_t st;
    sc_core_init(&c, NULL, sink_write, &s);
    for (long i = 0; i < iterations; i++) {
        uint8_t buf[80];
        size_t n = 1 + rnd() % sizeof buf;
        if (rnd() % 2) {
            uint8_t payload[SC_MAX_PAYLOAD];
            size_t len = rnd() % (SC_MAX_PAYLOAD + 1);
            for (size_t k = 0; k < len; k++)
                payload[k] = (uint8_t)rnd();
            n = sc_frame_encode((uint8_t)(rnd() % 7), (uint8_t)rnd(), payload, len, buf, sizeof buf);
            if (n && rnd() % 2)
                buf[rnd() % n] ^= (uint8_t)(1u << (rnd() % 8));
        } else {
            for (size_t k = 0; k < n; k++)
                buf[k] = (uint8_t)(rnd() % 4 ? rnd() : 0);
        }
        sc_core_rx(&c, buf, n);
        sc_core_step(&c, (uint16_t)(rnd() % 1024));
        s.len = 0;
        sc_core_state(&c, &st);
        if (st.target_um < c.cfg.size_min_um || st.target_um > c.cfg.size_max_um
            || st.pulse_us < c.cfg.pulse_neutral_us - c.cfg.pulse_span_us
            || st.pulse_us > c.cfg.pulse_neutral_us + c.cfg.pulse_span_us) {
            CHECK(0, "fuzz iteration %ld: target %u pulse %u", i, st.target_um, st.pulse_us);
            return;
        }
    }
    checks++;
}

int main(int argc, char **argv)
{
    long fuzz = argc > 1 ? atol(argv[1]) : 100000;
    test_vectors();
    test_boot_holds_and_target_commands();
    test_watchdog_holds_and_resumes();
    test_rejections_and_counters();
    test_fuzz(fuzz);
    printf("%d checks, %d failures (fuzz iterations: %ld)\n", checks, failures, fuzz);
    return failures ? 1 : 0;
}
