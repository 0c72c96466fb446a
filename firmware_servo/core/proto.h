/* Servo-link wire format (see PROTOCOL.md): frames, stream parser, message payloads. */
#ifndef SC_PROTO_H
#define SC_PROTO_H
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define SC_PROTO_VERSION 1u
#define SC_MAX_PAYLOAD 48u
#define SC_FRAME_OVERHEAD 5u                               /* version, type, seq, crc16 */
#define SC_MAX_DECODED (SC_MAX_PAYLOAD + SC_FRAME_OVERHEAD) /* 53 */
#define SC_MAX_ENCODED (SC_MAX_DECODED + 1u)                /* COBS, without the 0x00 */
#define SC_MAX_WIRE (SC_MAX_ENCODED + 1u)                   /* with the delimiter */

/* Message types. Host -> board below 0x80, board -> host from 0x80. */
enum {
    SC_MSG_PING = 0x01,        /* u32 token */
    SC_MSG_SET_TARGET = 0x02,  /* u32 target_um */
    SC_MSG_GET_CONFIG = 0x03,  /* empty */
    SC_MSG_SET_CONFIG = 0x04,  /* sc_config_t */
    SC_MSG_GET_VERSION = 0x05, /* empty */
    SC_MSG_ACK = 0x80,         /* u8 acked type */
    SC_MSG_PONG = 0x81,        /* u32 token */
    SC_MSG_CONFIG = 0x83,      /* sc_config_t */
    SC_MSG_VERSION = 0x85,     /* u8 protocol version, ASCII firmware version */
    SC_MSG_STATE = 0x90,       /* sc_state_t */
    SC_MSG_ERROR = 0xEE,       /* u8 code, u8 request type */
};

/* Error codes carried by SC_MSG_ERROR. */
enum {
    SC_ERR_UNKNOWN_TYPE = 1,
    SC_ERR_BAD_LENGTH = 2,
    SC_ERR_OUT_OF_RANGE = 3,
    SC_ERR_BAD_CONFIG = 4,
    SC_ERR_BAD_VERSION = 5,
};

/* State flags. */
enum {
    SC_FLAG_WATCHDOG = 0x01,     /* no valid frame for watchdog_ms: holding the size */
    SC_FLAG_HAS_TARGET = 0x02,   /* a target was received since boot */
    SC_FLAG_SATURATED = 0x04,    /* the P law is clipped to the servo speed range */
    SC_FLAG_SENSOR_FAULT = 0x08, /* length sensor out of its calibrated range: servo stopped */
    SC_FLAG_AT_TARGET = 0x10,    /* |target - size| <= 1 mm */
};

/* Parser results, one per delimiter (or per overflow). */
typedef enum {
    SC_PARSE_NONE = 0,
    SC_PARSE_FRAME = 1,
    SC_PARSE_ERR_OVERFLOW = -1, /* more than SC_MAX_ENCODED bytes before a delimiter */
    SC_PARSE_ERR_COBS = -2,
    SC_PARSE_ERR_SHORT = -3,    /* fewer than SC_FRAME_OVERHEAD decoded bytes */
    SC_PARSE_ERR_CRC = -4,
    SC_PARSE_ERR_VERSION = -5,  /* CRC fine, unknown protocol version (type/seq are valid) */
} sc_parse_result_t;

typedef struct {
    uint8_t version, type, seq, len;
    uint8_t payload[SC_MAX_PAYLOAD];
} sc_frame_t;

typedef struct {
    uint8_t buf[SC_MAX_ENCODED];
    uint8_t n;
    bool discarding; /* after an overflow: drop bytes until the next delimiter */
} sc_parser_t;

void sc_parser_init(sc_parser_t *p);
/* Feed one byte; on SC_PARSE_FRAME or SC_PARSE_ERR_VERSION *out holds the frame. */
sc_parse_result_t sc_parser_feed(sc_parser_t *p, uint8_t byte, sc_frame_t *out);

/* Encode a frame including the trailing 0x00; returns its length or 0 (payload too long). */
size_t sc_frame_encode(uint8_t type, uint8_t seq, const uint8_t *payload, size_t len,
                       uint8_t *out, size_t out_max);

/* Board configuration (all integers, SI-derived units in the names). */
typedef struct {
    uint16_t sigma_ms;         /* P-law time constant */
    uint32_t size_min_um;      /* accepted target range, within [284000, 414000] */
    uint32_t size_max_um;
    uint32_t rate_max_um_s;    /* size rate at full servo speed command */
    uint16_t adc_at_min;       /* ADC count at the S size (0.284 m) */
    uint16_t adc_at_max;       /* ADC count at the L size (0.414 m) */
    uint16_t pulse_neutral_us; /* servo stop pulse */
    uint16_t pulse_span_us;    /* pulse offset at full speed; neutral + span winds (contracts) */
    uint16_t watchdog_ms;      /* hold the size after this long without a valid frame */
} sc_config_t;
#define SC_CONFIG_LEN 24u

typedef struct {
    uint32_t size_um, target_um;
    int16_t servo_cmd_permille; /* normalised size-rate command, + expands */
    uint16_t pulse_us, adc_raw;
    uint8_t flags;
    uint16_t rx_frames, rx_crc_errors, rx_framing_errors, rx_rejected;
    uint16_t watchdog_trips, loop_overruns, tx_dropped;
    uint32_t uptime_ms;
} sc_state_t;
#define SC_STATE_LEN 33u

#define SC_SIZE_HARD_MIN_UM 284000u /* S size */
#define SC_SIZE_HARD_MAX_UM 414000u /* L size */

void sc_config_pack(const sc_config_t *c, uint8_t *out);
void sc_config_unpack(const uint8_t *in, sc_config_t *c);
bool sc_config_valid(const sc_config_t *c);
void sc_state_pack(const sc_state_t *s, uint8_t *out);
void sc_state_unpack(const uint8_t *in, sc_state_t *s);

void sc_put_u16(uint8_t *p, uint16_t v);
void sc_put_u32(uint8_t *p, uint32_t v);
uint16_t sc_get_u16(const uint8_t *p);
uint32_t sc_get_u32(const uint8_t *p);

#endif
