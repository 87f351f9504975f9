/*
 * fuzz_uplink.c - libFuzzer harness: arbitrary bytes into the firmware's receive path on the host port, as the
 * superloop takes them (host_uart_give, then host_pass = app_step + telem_poll), with a fresh boot per input.
 *
 * Per input: erased parameter flash, host_boot, the arming time in 20 ms passes against a healthy MS5837 (a C
 * model: the PROM and the raw values fuzz/run.py computes with host/ms5837_model.py), then disarmed by the
 * harness (the libFuzzer build boots once and copies that state back for every input: FUZZ_SNAPSHOT below; the
 * replay build boots for every input); then the input, 16 bytes per 1 ms pass (a little faster than the 9600-baud radio), then 300 ms more
 * in 10 ms passes.
 * After every pass the invariants hold, or the harness aborts (a crash for libFuzzer):
 *   - the PWM is inside the profile's band, and neutral once disarmed for two control periods;
 *   - armed only after a valid arm: the armed state is the one the firmware's own accepted arm/disarm
 *     COMMAND_ACKs (result_param2: 2 arm, 1 disarm) last announced on the downlink (starting disarmed);
 *   - every parameter in force is inside its box (params_check: range, whole numbers, order, not the
 *     vehicle's own id), and finite;
 *   - after the input (build without signing, 255 still the ground station), a PARAM_REQUEST_READ of index 0 is
 *     answered within one round of the paced parameter stream at the floor of its share (stream_answers).
 * AddressSanitizer and UndefinedBehaviorSanitizer catch the rest. Built without libFuzzer (FUZZ_STANDALONE, gcc
 * or clang) it replays the files named on its command line: the regression inputs (fuzz/regressions).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "abc_app_config.h"
#include "abc_bus.h"
#include "hal_host.h"
#include "params.h"
#include "telemetry.h"
#include "fuzz_sensor.h"   /* FUZZ_MS5837_ADDR, FUZZ_PROM (8 words), FUZZ_D1, FUZZ_D2: written by fuzz/run.py */


/* ---- the MS5837 on the bus ---- */
static const uint16_t k_prom[8] = FUZZ_PROM;
static int g_pending = -1;      /* command whose data the next read returns */
static uint32_t g_conv;         /* the value of the last conversion, 0 when none */

int host_i2c_write(uint8_t addr7, const uint8_t *buf, size_t n)
{
    uint8_t c;
    if (addr7 != FUZZ_MS5837_ADDR || n != 1u) {
        return ABC_BUS_ENACK;
    }
    c = buf[0];
    if (c == 0x1Eu) {
        g_pending = -1;
        g_conv = 0u;
    } else if (c == 0x00u || (c >= 0xA0u && c <= 0xAEu && (c & 1u) == 0u)) {
        g_pending = c;
    } else if ((c & 0xF0u) == 0x40u || (c & 0xF0u) == 0x50u) {
        g_conv = (c & 0xF0u) == 0x40u ? FUZZ_D1 : FUZZ_D2;
        g_pending = -1;
    } else {
        return ABC_BUS_ENACK;
    }
    return ABC_BUS_OK;
}

int host_i2c_read(uint8_t addr7, uint8_t *buf, size_t n)
{
    size_t i;
    if (addr7 != FUZZ_MS5837_ADDR) {
        return ABC_BUS_ENACK;
    }
    for (i = 0u; i < n; ++i) {
        buf[i] = 0u;
    }
    if (g_pending >= 0xA0) {
        uint16_t w = k_prom[(g_pending - 0xA0) / 2];
        if (n > 0u) buf[0] = (uint8_t)(w >> 8);
        if (n > 1u) buf[1] = (uint8_t)w;
    } else if (g_pending == 0x00) {
        if (n > 0u) buf[0] = (uint8_t)(g_conv >> 16);
        if (n > 1u) buf[1] = (uint8_t)(g_conv >> 8);
        if (n > 2u) buf[2] = (uint8_t)g_conv;
        g_conv = 0u;
    }
    g_pending = -1;
    return ABC_BUS_OK;
}

/* after the input: 300 ms of passes, 10 ms apart (the superloop is time-driven; a pass sends at most one paced
 * PARAM_VALUE, and 10 ms of the link carries about 10 bytes: fewer, longer passes send the same frames) */
#define FUZZ_TAIL_PASSES 30u
#define FUZZ_TAIL_PASS_US 10000u

/* ---- the invariants (the harness's own state: outside the snapshot) ---- */
#ifdef FUZZ_SNAPSHOT
#pragma clang section bss="" data=""
#endif
static uint32_t g_now;
static int g_expect_armed;
static uint32_t g_t_disarmed;
static uint8_t g_down[HOST_UART_BUF * 2u];
static uint32_t g_down_n;
static uint32_t g_down_hash;   /* FNV-1a of every downlink frame after the boot (the replay prints it) */
static int g_pv0_seen;         /* a PARAM_VALUE of index 0 went down since the harness's own read */
static int32_t g_rx_input;     /* frames received from the input (before the harness's own read) */
static uint32_t g_cmds_input;  /* commands applied from the input */

static void fail(const char *what)
{
    fprintf(stderr, "fuzz_uplink: invariant broken at t = %u us: %s (pwm %d, armed %d, expected %d)\n",
            (unsigned)g_now, what, (int)host_get(HOST_PWM), (int)host_telem(HOST_TELEM_ARMED), g_expect_armed);
    abort();
}

/* the downlink's frames (the firmware's own, whole: the port's buffer is drained every pass); the arm/disarm acks */
static void scan_downlink(void)
{
    uint32_t pos = 0u;
    g_down_n += host_uart_take(g_down + g_down_n, (uint32_t)sizeof(g_down) - g_down_n);
    while (g_down_n - pos >= 12u) {
        uint32_t len, flen, msgid;
        if (g_down[pos] != 0xFDu) {
            fail("the downlink is not a sequence of MAVLink 2 frames");
        }
        len = g_down[pos + 1u];
        flen = 12u + len + ((g_down[pos + 2u] & 1u) ? 13u : 0u);
        if (g_down_n - pos < flen) {
            break;
        }
        msgid = g_down[pos + 7u] | ((uint32_t)g_down[pos + 8u] << 8) | ((uint32_t)g_down[pos + 9u] << 16);
        if (msgid == 22u && len >= 8u && g_down[pos + 16u] == 0u && g_down[pos + 17u] == 0u) {
            g_pv0_seen = 1;   /* PARAM_VALUE: param_value f32, param_count u16, param_index u16 (= 0), ... */
        }
        if (msgid == 77u) {   /* COMMAND_ACK: command u16, result u8, progress u8, result_param2 i32, ... */
            uint8_t p[10] = {0};
            memcpy(p, &g_down[pos + 10u], len < sizeof(p) ? len : sizeof(p));
            if ((p[0] | (p[1] << 8)) == 400 && p[2] == 0u) {   /* MAV_CMD_COMPONENT_ARM_DISARM, ACCEPTED */
                int32_t tag = (int32_t)((uint32_t)p[4] | ((uint32_t)p[5] << 8) | ((uint32_t)p[6] << 16) |
                                        ((uint32_t)p[7] << 24));
                if (tag == 2) {
                    g_expect_armed = 1;
                } else if (tag == 1) {
                    if (g_expect_armed) {
                        g_t_disarmed = g_now;
                    }
                    g_expect_armed = 0;
                } else {
                    fail("an accepted arm/disarm ack without its tag");
                }
            }
        }
        {
            uint32_t k;
            for (k = 0u; k < flen; ++k) {
                g_down_hash = (g_down_hash ^ g_down[pos + k]) * 16777619u;
            }
        }
        pos += flen;
    }
    memmove(g_down, g_down + pos, g_down_n - pos);
    g_down_n -= pos;
}

static void check(void)
{
    uint32_t i;
    int32_t pwm = host_get(HOST_PWM);
    scan_downlink();
    if (host_telem(HOST_TELEM_DROPPED) != 0) {
        fail("the port's UART buffer overflowed (the oracle would miss acks)");
    }
    if (pwm < (int32_t)APP_PWM_MIN_US || pwm > (int32_t)APP_PWM_MAX_US) {
        fail("PWM outside the band");
    }
    if (host_telem(HOST_TELEM_ARMED) != g_expect_armed) {
        fail("armed state not the one the last accepted arm/disarm ack announced");
    }
    if (!g_expect_armed && (uint32_t)(g_now - g_t_disarmed) > 2u * APP_PERIOD_US &&
        pwm != (int32_t)APP_PWM_NEUTRAL_US) {
        fail("disarmed, yet the PWM is not neutral");
    }
    for (i = 0u; i < host_param_count(); ++i) {
        float v = host_param_get(i);
        if (!isfinite(v) || !host_param_ok(i)) {
            fail("a parameter outside its box");
        }
    }
}

static void pass(uint32_t t)
{
    g_now = t;
    host_pass(t);
}

#ifndef ABC_SIGNING
/* X.25 CRC (CRC-16/MCRF4XX) of MAVLink, one byte */
static uint16_t crc_x25(uint16_t crc, uint8_t b)
{
    uint8_t tmp = (uint8_t)(b ^ (uint8_t)(crc & 0xFFu));
    tmp ^= (uint8_t)(tmp << 4);
    return (uint16_t)((crc >> 8) ^ ((uint16_t)tmp << 8) ^ ((uint16_t)tmp << 3) ^ (tmp >> 4));
}

/* The parameter stream answers after the input: once the uplink has been quiet past the parser's gap, the ground
 * station (255, 190) reads index 0; its PARAM_VALUE must come within one round of the paced list at the floor of
 * its share (every parameter once, FUZZ_PV_FRAME bytes each at 5 % of the link), plus two frames. Only while 255
 * is the ground station in force (an input may have moved SYSID_MYGCS; the build without signing: this harness
 * has no key to sign with). */
#define FUZZ_PV_FRAME 37u
static void stream_answers(uint32_t t)
{
    const int32_t gcs = params_find("SYSID_MYGCS");
    const uint32_t share_bps = APP_UART_BAUD / 10u / 20u;
    const uint32_t bound_us = (uint32_t)(((uint64_t)(host_param_count() + 2u) * FUZZ_PV_FRAME * 1000000u) / share_bps);
    uint8_t f[12 + 4] = {0xFDu, 4u, 0u, 0u, 0u, 255u, 190u, 20u, 0u, 0u, 0u, 0u, 1u, 1u, 0u, 0u};
    uint16_t crc = 0xFFFFu;
    uint32_t k, t0;
    if (gcs < 0 || host_param_get((uint32_t)gcs) != 255.0f) {
        return;
    }
    for (k = 0u; k < 15u; ++k) {   /* 150 ms of quiet: a partial frame of the input is dropped */
        t += FUZZ_TAIL_PASS_US;
        pass(t);
        check();
    }
    for (k = 1u; k < 14u; ++k) {
        crc = crc_x25(crc, f[k]);
    }
    crc = crc_x25(crc, 214u);      /* PARAM_REQUEST_READ's CRC_EXTRA */
    f[14] = (uint8_t)crc;
    f[15] = (uint8_t)(crc >> 8);
    g_pv0_seen = 0;
    (void)host_uart_give(f, sizeof(f));
    for (t0 = t; !g_pv0_seen; ) {
        if ((uint32_t)(t - t0) > bound_us) {
            fail("the parameter stream did not answer a read within one paced round after the input");
        }
        t += FUZZ_TAIL_PASS_US;
        pass(t);
        check();
    }
}
#endif

/* The boot every input starts from: erased flash, host_boot, the arming time in 20 ms passes, disarmed. Returns the
 * time after it. */
static uint32_t boot(void)
{
    uint32_t t;
    (void)host_param_file((const char *)0);   /* an erased flash, as a new board */
    g_pending = -1;
    g_conv = 0u;
    g_down_n = 0u;
    g_now = 0u;
    host_boot(0u);
    for (t = 20000u; t <= 3600000u; t += 20000u) {   /* the arming time */
        pass(t);
        g_down_n = 0u;
        (void)host_uart_take(g_down, (uint32_t)sizeof(g_down));
    }
    if (host_get(HOST_MODE) != 1) {
        fail("the boot did not reach depth control");
    }
    host_set_armed(0);
    return t;
}

#ifdef FUZZ_SNAPSHOT
/* The booted state, kept once and copied back per input (fuzz/snapshot_section.h): every global and static of
 * the application, the host port and the MAVLink library (and the harness's sensor model) lives in the sections
 * abc_state_bss / abc_state_data, whose bounds the linker gives. The copy is word by word through volatile
 * pointers, outside AddressSanitizer: it copies the globals' redzones as they are (their shadow is untouched). */
extern char __start_abc_state_bss[], __stop_abc_state_bss[], __start_abc_state_data[], __stop_abc_state_data[];
static uint64_t *g_snap;
static uint32_t g_snap_t;

__attribute__((no_sanitize("address", "undefined"))) static void copy_words(char *dst, const char *src, size_t n)
{
    volatile uint64_t *d = (volatile uint64_t *)(void *)dst;
    const volatile uint64_t *s = (const volatile uint64_t *)(const void *)src;
    size_t i;
    for (i = 0u; i < n / 8u; ++i) {
        d[i] = s[i];
    }
}

static uint32_t start(void)
{
    const size_t nb = (size_t)(__stop_abc_state_bss - __start_abc_state_bss);
    const size_t nd = (size_t)(__stop_abc_state_data - __start_abc_state_data);
    if (g_snap == NULL) {
        g_snap_t = boot();
        g_snap = (uint64_t *)malloc(nb + nd + 16u);
        if (g_snap == NULL || (nb % 8u) != 0u || (nd % 8u) != 0u) {
            fail("the state snapshot (section sizes not whole words, or no memory)");
        }
        copy_words((char *)g_snap, __start_abc_state_bss, nb);
        copy_words((char *)g_snap + nb, __start_abc_state_data, nd);
    } else {
        copy_words(__start_abc_state_bss, (const char *)g_snap, nb);
        copy_words(__start_abc_state_data, (const char *)g_snap + nb, nd);
    }
    g_down_n = 0u;
    g_now = g_snap_t;
    return g_snap_t;
}
#else
static uint32_t start(void)
{
    return boot();
}
#endif

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    uint32_t t = start();
    size_t pos = 0u;
    g_down_hash = 2166136261u;
    g_expect_armed = 0;
    g_t_disarmed = t;
    while (pos < size) {
        size_t k = size - pos < 16u ? size - pos : 16u;
        (void)host_uart_give(data + pos, (uint32_t)k);
        pos += k;
        t += 1000u;
        pass(t);
        check();
    }
    for (pos = 0u; pos < FUZZ_TAIL_PASSES; ++pos) {   /* the answers, paced or not: 300 ms in 10 ms passes */
        t += FUZZ_TAIL_PASS_US;
        pass(t);
        check();
    }
    g_rx_input = host_telem(HOST_TELEM_RX_FRAMES);
    g_cmds_input = telem_count(TELEM_COUNT_CMDS_APPLIED);
#ifndef ABC_SIGNING
    stream_answers(t);
#endif
    return 0;
}

#ifdef FUZZ_STANDALONE
/* replay: every file named, one input each (the regression inputs) */
int main(int argc, char **argv)
{
    int i;
    for (i = 1; i < argc; ++i) {
        static uint8_t buf[1u << 16];
        size_t n;
        FILE *f = fopen(argv[i], "rb");
        if (f == NULL) {
            fprintf(stderr, "fuzz_uplink: cannot open %s\n", argv[i]);
            return 2;
        }
        n = fread(buf, 1u, sizeof(buf), f);
        (void)fclose(f);
        (void)LLVMFuzzerTestOneInput(buf, n);
        printf("%s: %u bytes, invariants held, armed %d, frames received %d, commands applied %u, downlink %08x\n",
               argv[i], (unsigned)n, g_expect_armed, (int)g_rx_input, (unsigned)g_cmds_input, (unsigned)g_down_hash);
    }
    return 0;
}
#endif
