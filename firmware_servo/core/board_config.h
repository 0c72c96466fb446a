/* Board configuration defaults (calibration of this board's length sensor and servo).
 * SET_CONFIG overrides them at run time; the AVR build keeps the override in EEPROM. */
#ifndef SC_BOARD_CONFIG_H
#define SC_BOARD_CONFIG_H

#define SC_LOOP_HZ 400u             /* control loop rate */
#define SC_TELEMETRY_DIVIDER 8u     /* STATE every 8 loops: 50 Hz */

#define SC_DEFAULT_SIGMA_MS 150u            /* P-law time constant sigma */
#define SC_DEFAULT_SIZE_MIN_UM 284000u      /* S size */
#define SC_DEFAULT_SIZE_MAX_UM 414000u      /* L size */
#define SC_DEFAULT_RATE_MAX_UM_S 80600u     /* DS3230 8.06 rad/s x 40 mm turntable / 4 gaps */
#define SC_DEFAULT_ADC_AT_MIN 102u          /* potentiometer 0.5 V at S size (AVCC 5 V) */
#define SC_DEFAULT_ADC_AT_MAX 921u          /* potentiometer 4.5 V at L size */
#define SC_DEFAULT_PULSE_NEUTRAL_US 1500u
#define SC_DEFAULT_PULSE_SPAN_US 500u
#define SC_DEFAULT_WATCHDOG_MS 250u

#endif
