/*
 * selftest_main.c - BOARD BRING-UP SELF-TEST. NOT THE APPLICATION: no sensor loop, no
 * controller. It brings the board up (clock, time base, ESC PWM at neutral, I2C, USART,
 * watchdog), then loops: refresh the watchdog, hold the ESC at neutral, echo what the radio
 * receives, and once a second report over the USART the clock status, the uptime and whether
 * an MS5837 answers at 0x76 (PROM word 0 read). Built by `make -C firmware_stm32 board-test-elf`.
 *
 * On the bench: a scope on the PWM pin shows 1500 us pulses at 50 Hz; a USB-serial adapter on
 * the USART pins (9600 8N1) shows one line a second.
 */
#include <stddef.h>
#include <stdint.h>

#include "board.h"

#define SELFTEST_MS5837_ADDR 0x76u
#define SELFTEST_PROM_WORD0  0xA0u

static void put_str(const char *s)
{
    size_t n = 0u;

    while (s[n] != '\0') {
        n++;
    }
    (void)board_uart_write((const uint8_t *)s, n);
}

/* Decimal of v (with a '-' when negative). */
static void put_int(int32_t v)
{
    char buf[12];
    size_t i = sizeof buf;
    uint32_t u = (v < 0) ? (uint32_t)0u - (uint32_t)v : (uint32_t)v;

    do {
        buf[--i] = (char)('0' + (u % 10u));
        u /= 10u;
    } while (u != 0u && i > 1u);
    if (v < 0) {
        buf[--i] = '-';
    }
    (void)board_uart_write((const uint8_t *)&buf[i], sizeof buf - i);
}

static int probe_ms5837(void)
{
    const abc_bus_t *bus = board_i2c_bus();
    uint8_t cmd = SELFTEST_PROM_WORD0;
    uint8_t word[2];
    int rc = bus->write(bus->ctx, SELFTEST_MS5837_ADDR, &cmd, 1u);

    if (rc == ABC_BUS_OK) {
        rc = bus->read(bus->ctx, SELFTEST_MS5837_ADDR, word, sizeof word);
    }
    return rc;
}

int main(void)
{
    int init_rc = board_init();
    uint32_t last_report = board_millis();
    uint8_t rx[32];

    put_str("\r\nabc-depth board self-test (not the application)\r\n");

    for (;;) {
        size_t n;

        board_watchdog_refresh();
        (void)board_pwm_write_us((uint16_t)BOARD_PWM_NEUTRAL_US);

        n = board_uart_read(rx, sizeof rx);
        if (n > 0u) {
            (void)board_uart_write(rx, n);
        }

        if ((uint32_t)(board_millis() - last_report) >= 1000u) {
            board_diag_t d;

            last_report += 1000u;
            board_diag(&d);
            put_str("init ");
            put_int(init_rc);
            put_str(" clock ");
            put_int(d.clock_status);
            put_str(" up_ms ");
            put_int((int32_t)(board_millis() & 0x7FFFFFFFu));
            put_str(" ms5837 ");
            put_int(probe_ms5837());
            put_str(" i2c_rec ");
            put_int((int32_t)(d.i2c_recoveries & 0x7FFFFFFFu));
            put_str(" tx_drop ");
            put_int((int32_t)(d.uart_tx_dropped & 0x7FFFFFFFu));
            put_str("\r\n");
        }
    }
}
