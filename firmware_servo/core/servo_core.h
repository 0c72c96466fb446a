/* Board logic without any hardware dependency: command handling, P controller, watchdog,
 * calibration. The platform feeds received bytes, calls sc_core_step() at SC_LOOP_HZ with the
 * length-sensor ADC count, outputs sc_core_pulse_us() and transmits what the write callback gets. */
#ifndef SC_SERVO_CORE_H
#define SC_SERVO_CORE_H
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "board_config.h"
#include "proto.h"

#ifndef FW_VERSION
#define FW_VERSION "unknown"
#endif

/* Transmit a whole frame or nothing: return len if accepted, 0 if there is no room. */
typedef size_t (*sc_write_fn)(void *ctx, const uint8_t *data, size_t len);

typedef struct {
    sc_config_t cfg;
    sc_parser_t parser;
    sc_write_fn write;
    void *write_ctx;
    uint32_t ticks, last_rx_tick;
    uint32_t target_um;
    float size_m;
    sc_state_t st; /* last published values and counters */
    uint8_t tx_seq;
    bool link_ok, started, config_dirty;
} sc_core_t;

void sc_config_defaults(sc_config_t *c);
void sc_core_init(sc_core_t *c, const sc_config_t *cfg, sc_write_fn write, void *ctx);
void sc_core_rx(sc_core_t *c, const uint8_t *data, size_t len);
void sc_core_step(sc_core_t *c, uint16_t adc_raw);
void sc_core_note_overrun(sc_core_t *c);
uint16_t sc_core_pulse_us(const sc_core_t *c);
void sc_core_state(const sc_core_t *c, sc_state_t *out);
const char *sc_firmware_version(void);

#endif
