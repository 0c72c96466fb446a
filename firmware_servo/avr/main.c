/* Arduino Nano (ATmega328P, 16 MHz) layer, bare avr-libc (no Arduino core):
 *   USART0 115200 8N1, interrupt driven (RX ring 64 B, TX ring 128 B; frames that do not fit
 *   are dropped whole and counted);
 *   servo pulse on D9 = PB1 toggled by the Timer1 compare interrupt (no hardware PWM),
 *   one pulse per 10 ms frame (SERVO_FRAME_US), 0.5 us resolution;
 *   length sensor on A0 (ADC0, AVCC reference), 4 conversions averaged per loop;
 *   Timer2 at 2 kHz paces the 400 Hz control loop; CPU idles in between;
 *   the hardware watchdog resets the MCU if the loop stalls for 250 ms (USE_WDT=0 disables it,
 *   e.g. for the old Nano bootloader that loops on watchdog resets);
 *   SET_CONFIG is persisted to EEPROM one byte per loop, so the loop never blocks. */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "../core/crc16.h"
#include "../core/servo_core.h"

#ifndef USE_WDT
#define USE_WDT 1
#endif

#define BAUD 115200UL
#ifndef SERVO_FRAME_US
#define SERVO_FRAME_US 10000u /* 100 Hz frames: the DS3230 is a digital servo; 20000 for analog ones */
#endif
#define T1_TICKS_PER_US 2u /* Timer1 prescaler 8 */
#define LOOP_DIV 5u        /* 2 kHz / 5 = 400 Hz */

/* --- UART ------------------------------------------------------------------------------- */
static volatile uint8_t rx_buf[64], tx_buf[128];
static volatile uint8_t rx_head, rx_tail, tx_head, tx_tail;
static volatile uint8_t rx_overflow;

ISR(USART_RX_vect)
{
    /* drain while RXC0 is set; the final UCSR0A read also tells simavr the FIFO has room */
    while (UCSR0A & _BV(RXC0)) {
        uint8_t b = UDR0;
        uint8_t next = (uint8_t)((rx_head + 1u) & (sizeof rx_buf - 1u));
        if (next == rx_tail) {
            rx_overflow = 1;
        } else {
            rx_buf[rx_head] = b;
            rx_head = next;
        }
    }
}

ISR(USART_UDRE_vect)
{
    if (tx_head == tx_tail) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[tx_tail];
    tx_tail = (uint8_t)((tx_tail + 1u) & (sizeof tx_buf - 1u));
}

static size_t uart_write(void *ctx, const uint8_t *data, size_t len)
{
    (void)ctx;
    uint8_t used = (uint8_t)((tx_head - tx_tail) & (sizeof tx_buf - 1u));
    if (len > (size_t)(sizeof tx_buf - 1u - used))
        return 0;
    for (size_t i = 0; i < len; i++) {
        tx_buf[tx_head] = data[i];
        tx_head = (uint8_t)((tx_head + 1u) & (sizeof tx_buf - 1u));
    }
    UCSR0B |= _BV(UDRIE0);
    return len;
}

static void uart_init(void)
{
    UCSR0A = _BV(U2X0);
    UBRR0 = (uint16_t)(F_CPU / (8UL * BAUD) - 1UL); /* 16: 117647 baud, +2.1 % */
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

/* --- servo pulse (Timer1 CTC, toggling PB1 in the compare interrupt) --------------------- */
static volatile uint16_t pulse_ticks_next = SC_DEFAULT_PULSE_NEUTRAL_US * T1_TICKS_PER_US;

ISR(TIMER1_COMPA_vect)
{
    static uint8_t high;
    static uint16_t width;
    if (high) {
        PORTB &= (uint8_t)~_BV(PB1);
        OCR1A = (uint16_t)(SERVO_FRAME_US * T1_TICKS_PER_US - width - 1u);
        high = 0;
    } else {
        width = pulse_ticks_next;
        PORTB |= _BV(PB1);
        OCR1A = (uint16_t)(width - 1u);
        high = 1;
    }
}

static void servo_init(void)
{
    DDRB |= _BV(DDB1);
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS11); /* CTC on OCR1A, clk/8 */
    OCR1A = 1000;
    TIMSK1 = _BV(OCIE1A);
}

/* --- loop timer (Timer2 CTC at 2 kHz) ----------------------------------------------------- */
static volatile uint8_t loop_due, loop_missed;

ISR(TIMER2_COMPA_vect)
{
    static uint8_t div;
    if (++div >= LOOP_DIV) {
        div = 0;
        if (loop_due)
            loop_missed = 1;
        loop_due = 1;
    }
}

static void timer2_init(void)
{
    TCCR2A = _BV(WGM21);  /* CTC */
    TCCR2B = _BV(CS22);   /* clk/64 = 250 kHz */
    OCR2A = 124;          /* 2 kHz */
    TIMSK2 = _BV(OCIE2A);
}

/* --- ADC ------------------------------------------------------------------------------ */
static void adc_init(void)
{
    ADMUX = _BV(REFS0); /* AVCC reference, channel 0 */
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0); /* clk/128 */
    DIDR0 = _BV(ADC0D);
}

static uint16_t adc_read_avg4(void)
{
    uint16_t sum = 0;
    for (uint8_t i = 0; i < 4; i++) {
        ADCSRA |= _BV(ADSC);
        while (ADCSRA & _BV(ADSC)) {
        }
        sum += ADC;
    }
    return (uint16_t)((sum + 2u) >> 2);
}

/* --- configuration in EEPROM ---------------------------------------------------------- */
#define EE_MAGIC 0x5253u /* "RS" */
typedef struct {
    uint16_t magic;
    uint8_t cfg[SC_CONFIG_LEN];
    uint16_t crc;
} ee_image_t;
static ee_image_t EEMEM ee_config;
static ee_image_t ee_pending;
static uint8_t ee_cursor = sizeof(ee_image_t); /* == size: nothing to write */

static bool ee_load(sc_config_t *cfg)
{
    ee_image_t img;
    eeprom_read_block(&img, &ee_config, sizeof img);
    if (img.magic != EE_MAGIC || img.crc != sc_crc16(img.cfg, sizeof img.cfg))
        return false;
    sc_config_unpack(img.cfg, cfg);
    return sc_config_valid(cfg);
}

static void ee_schedule(const sc_config_t *cfg)
{
    ee_pending.magic = EE_MAGIC;
    sc_config_pack(cfg, ee_pending.cfg);
    ee_pending.crc = sc_crc16(ee_pending.cfg, sizeof ee_pending.cfg);
    ee_cursor = 0;
}

static void ee_service(void)
{
    if (ee_cursor >= sizeof(ee_image_t) || !eeprom_is_ready())
        return;
    eeprom_update_byte((uint8_t *)&ee_config + ee_cursor, ((const uint8_t *)&ee_pending)[ee_cursor]);
    ee_cursor++;
}

/* --- main ------------------------------------------------------------------------------- */
static sc_core_t core;

static void drain_rx(void)
{
    while (rx_tail != rx_head) {
        uint8_t b = rx_buf[rx_tail];
        rx_tail = (uint8_t)((rx_tail + 1u) & (sizeof rx_buf - 1u));
        sc_core_rx(&core, &b, 1);
    }
}

int main(void)
{
    MCUSR = 0;
    wdt_disable();
    sc_config_t cfg;
    sc_core_init(&core, ee_load(&cfg) ? &cfg : NULL, uart_write, NULL);
    uart_init();
    adc_init();
    servo_init();
    timer2_init();
    set_sleep_mode(SLEEP_MODE_IDLE);
#if USE_WDT
    wdt_enable(WDTO_250MS);
#endif
    sei();
    for (;;) {
        drain_rx();
        if (loop_due) {
            loop_due = 0;
            sc_core_step(&core, adc_read_avg4());
            uint16_t ticks = (uint16_t)(sc_core_pulse_us(&core) * T1_TICKS_PER_US);
            ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { pulse_ticks_next = ticks; }
            if (loop_missed || rx_overflow) {
                if (loop_missed)
                    sc_core_note_overrun(&core);
                if (rx_overflow)
                    core.st.rx_framing_errors++;
                loop_missed = rx_overflow = 0;
            }
            if (core.config_dirty) {
                core.config_dirty = false;
                ee_schedule(&core.cfg);
            }
            ee_service();
            wdt_reset();
        }
        cli();
        if (!loop_due && rx_tail == rx_head) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
