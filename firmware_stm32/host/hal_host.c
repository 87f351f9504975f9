/*
 * hal_host.c - the host port of abc_hal.h: the whole application runs on the PC.
 *
 * Time is set by the simulator (host_pass), the PWM is read back by it, and the I2C bus
 * is played by a Python model of the MS5837 (host/ms5837_model.py) through two cffi
 * "extern Python" callbacks. The same contracts as the STM32 port, including the PWM clamp.
 */
#include "abc_hal.h"
#include "abc_app_config.h"
#include "abc_law.h"
#include "app.h"
#include "gcs.h"
#include "hal_host.h"
#include "params.h"
#include "telemetry.h"

#include <stdio.h>
#include <string.h>

static uint32_t g_now_us;
static uint16_t g_pwm_us = APP_PWM_NEUTRAL_US;
static uint32_t g_wdt_refreshes;
static uint32_t g_bus_errors;
static uint8_t g_tx[HOST_UART_BUF];
static uint32_t g_tx_len;
static uint32_t g_tx_dropped;
static uint8_t g_rx[HOST_UART_BUF];
static uint32_t g_rx_head, g_rx_tail;
static app_t g_app;
static telem_t g_telem;
static int32_t g_log_depth[HOST_LOG_MAX];
static int32_t g_log_pwm[HOST_LOG_MAX];
static uint32_t g_log_time[HOST_LOG_MAX];
static int32_t g_log_sp[HOST_LOG_MAX];
static uint32_t g_log_n;
/* the parameter flash: two sectors in RAM, kept in a file (host_param_file) after every change */
static uint8_t g_flash[ABC_HAL_PARAM_SECTORS][HOST_PARAM_SECTOR_BYTES];
static char g_flash_path[1024];
static int32_t g_flash_cut = -1;   /* words still programmed before the power is cut; -1: no cut */
static uint32_t g_flash_erases, g_flash_programs;
static uint32_t g_sector_bytes = HOST_PARAM_SECTOR_BYTES;   /* host_param_sector_bytes: a smaller log */
/* a torn power cut (host_param_cut): at the n-th word programmed (kind 0) or the n-th erase (kind 1) */
static struct {
    int32_t kind, n;
    uint32_t rng;
    uint8_t armed, fired;
} g_tear;
/* the chip's unique id on the host port: a fixed, documented value ("ABCDEPTHHOST") */
static const uint8_t k_host_uid[12] = {'A', 'B', 'C', 'D', 'E', 'P', 'T', 'H', 'H', 'O', 'S', 'T'};

static int bus_write(void *ctx, uint8_t addr7, const uint8_t *buf, size_t n)
{
    int r;
    (void)ctx;
    r = host_i2c_write(addr7, buf, n);
    if (r != 0) {
        g_bus_errors += 1u;
    }
    return r;
}

static int bus_read(void *ctx, uint8_t addr7, uint8_t *buf, size_t n)
{
    int r;
    (void)ctx;
    r = host_i2c_read(addr7, buf, n);
    if (r != 0) {
        g_bus_errors += 1u;
    }
    return r;
}

static const abc_bus_t g_bus = { bus_write, bus_read, (void *)0 };

int abc_hal_init(void)
{
    g_pwm_us = APP_PWM_NEUTRAL_US;
    g_tx_len = 0u;
    g_rx_head = g_rx_tail = 0u;
    return 0;
}

uint32_t abc_hal_micros(void)
{
    return g_now_us;
}

uint32_t abc_hal_millis(void)
{
    return g_now_us / 1000u;
}

uint16_t abc_hal_pwm_write_us(uint16_t us)
{
    /* the port clamps to the safe band whatever the caller asks */
    g_pwm_us = us < APP_PWM_MIN_US ? (uint16_t)APP_PWM_MIN_US : (us > APP_PWM_MAX_US ? (uint16_t)APP_PWM_MAX_US : us);
    return g_pwm_us;
}

size_t abc_hal_uart_write(const uint8_t *buf, size_t n)
{
    size_t i;
    for (i = 0u; i < n; ++i) {
        if (g_tx_len >= HOST_UART_BUF) {
            g_tx_dropped += (uint32_t)(n - i);
            return i;
        }
        g_tx[g_tx_len++] = buf[i];
    }
    return n;
}

size_t abc_hal_uart_read(uint8_t *buf, size_t max)
{
    size_t n = 0u;
    while (n < max && g_rx_tail != g_rx_head) {
        buf[n++] = g_rx[g_rx_tail];
        g_rx_tail = (g_rx_tail + 1u) % HOST_UART_BUF;
    }
    return n;
}

void abc_hal_watchdog_refresh(void)
{
    g_wdt_refreshes += 1u;
}

void abc_hal_idle(void)
{
    /* nothing: the simulator sets the time of the next pass (host_pass) */
}

const abc_bus_t *abc_hal_i2c_bus(void)
{
    return &g_bus;
}

void abc_hal_status(abc_hal_status_t *out)
{
    out->flags = 0u;
    out->uart_tx_dropped = g_tx_dropped;
    out->uart_rx_dropped = 0u;
    out->bus_errors = g_bus_errors;
    out->bus_recoveries = 0u;
    out->watchdog_resets = 0u;  /* the host port has no watchdog reset */
    out->pwm_us = g_pwm_us;
}

static void flash_save(void)
{
    FILE *f;
    if (g_flash_path[0] == '\0') {
        return;
    }
    f = fopen(g_flash_path, "wb");
    if (f != NULL) {
        (void)fwrite(g_flash, 1u, sizeof(g_flash), f);
        (void)fclose(f);
    }
}

uint32_t abc_hal_param_sector_size(void)
{
    return g_sector_bytes;
}

/* xorshift32: the torn bits of a power cut (seeded by host_param_cut) */
static uint32_t tear_rand(void)
{
    uint32_t x = g_tear.rng;
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    g_tear.rng = x;
    return x;
}

/* 1 when this operation (kind 0 a word, 1 an erase) is the one the power cut tears; after it nothing reaches
 * the flash (power_off) */
static int tear_now(int32_t kind)
{
    if (!g_tear.armed || g_tear.kind != kind) {
        return 0;
    }
    if (g_tear.n > 0) {
        g_tear.n -= 1;
        return 0;
    }
    g_tear.armed = 0u;
    g_tear.fired = 1u;
    return 1;
}

static int power_off(void)
{
    return g_tear.fired || g_flash_cut == 0;
}

int abc_hal_param_read(uint32_t s, uint32_t off, void *buf, uint32_t n)
{
    if (s >= ABC_HAL_PARAM_SECTORS || off > g_sector_bytes || n > g_sector_bytes - off) {
        return -1;
    }
    memcpy(buf, &g_flash[s][off], n);
    return 0;
}

int abc_hal_param_erase(uint32_t s)
{
    if (s >= ABC_HAL_PARAM_SECTORS) {
        return -1;
    }
    if (power_off()) {
        return 0;                               /* the power is gone: nothing changes any more */
    }
    if (tear_now(1)) {
        /* an erase cut short: a prefix erased, then every word with some of its bits set (erasing sets bits to
         * 1; where it stopped, any mix), the rest as it was */
        uint32_t words = g_sector_bytes / 4u, done = tear_rand() % (words + 1u), i, w;
        uint32_t torn = done + tear_rand() % (words - done + 1u);
        for (i = 0u; i < words; ++i) {
            memcpy(&w, &g_flash[s][4u * i], 4u);
            w = i < done ? 0xFFFFFFFFu : i < torn ? (w | tear_rand()) : w;
            memcpy(&g_flash[s][4u * i], &w, 4u);
        }
    } else {
        memset(g_flash[s], 0xFF, g_sector_bytes);
    }
    g_flash_erases += 1u;
    flash_save();
    return 0;
}

int abc_hal_param_busy(void)
{
    return 0;                                   /* the erase above is done when it returns */
}

int abc_hal_param_program(uint32_t s, uint32_t off, const uint32_t *words, uint32_t n)
{
    uint32_t i, k;
    if (s >= ABC_HAL_PARAM_SECTORS || (off & 3u) != 0u || off > g_sector_bytes ||
        n > (g_sector_bytes - off) / 4u) {
        return -1;
    }
    g_flash_programs += 1u;
    for (i = 0u; i < n; ++i) {
        uint32_t clear;
        if (power_off()) {
            break;   /* the power went: nothing more reaches the flash (until host_param_file, a power cycle) */
        }
        if (g_flash_cut > 0) {
            g_flash_cut -= 1;
        }
        clear = ~words[i];
        if (tear_now(0)) {
            clear &= tear_rand();     /* a word cut short: some of the bits it clears are cleared */
        }
        for (k = 0u; k < 4u; ++k) {   /* programming clears bits only, as flash does */
            g_flash[s][off + 4u * i + k] &= (uint8_t)~(clear >> (8u * k));
        }
    }
    flash_save();
    return 0;
}

void abc_hal_unique_id(uint8_t out[12])
{
    memcpy(out, k_host_uid, sizeof(k_host_uid));
}

int host_param_file(const char *path)
{
    FILE *f;
    size_t n = 0u;
    memset(g_flash, 0xFF, sizeof(g_flash));
    g_flash_path[0] = '\0';
    g_flash_cut = -1;
    memset(&g_tear, 0, sizeof(g_tear));
    if (path == NULL || path[0] == '\0') {
        return 0;   /* no file: an erased flash that lives as long as the process */
    }
    if (strlen(path) >= sizeof(g_flash_path)) {
        return -1;
    }
    strcpy(g_flash_path, path);
    f = fopen(path, "rb");
    if (f != NULL) {
        n = fread(g_flash, 1u, sizeof(g_flash), f);
        (void)fclose(f);
    }
    (void)n;   /* a short (or missing) file: the rest reads as erased */
    return 0;
}

void host_param_cut_after(int32_t words)
{
    g_flash_cut = words;
}

void host_param_cut(int32_t kind, int32_t n, uint32_t seed)
{
    g_tear.kind = kind;
    g_tear.n = n;
    g_tear.rng = seed != 0u ? seed : 0x9E3779B9u;
    g_tear.armed = kind >= 0 ? 1u : 0u;
    g_tear.fired = 0u;
}

int host_param_sector_bytes(uint32_t bytes)
{
    if (bytes < 64u || bytes > HOST_PARAM_SECTOR_BYTES || (bytes & 3u) != 0u) {
        return -1;
    }
    g_sector_bytes = bytes;
    return 0;
}

uint32_t host_param_stat(int what)
{
    switch (what) {
    case 100: return g_flash_erases;
    case 101: return g_flash_programs;
    case 102: return g_tear.fired;
#ifdef ABC_SIGNING
    case 103: return (uint32_t)params_sign_ts();
    case 104: return (uint32_t)(params_sign_ts() >> 32);
#endif
    default: return params_stat(what);
    }
}

/* ---- simulator side ---------------------------------------------------------------- */

static void log_hook(const app_t *app, void *ctx)
{
    (void)ctx;
    if (g_log_n < HOST_LOG_MAX) {
        g_log_depth[g_log_n] = app->ctl.started ? app->ctl.zm : app->depth_um;
        g_log_pwm[g_log_n] = (int32_t)app->pwm_us;
        g_log_time[g_log_n] = g_now_us;
        g_log_sp[g_log_n] = app->ctl.started ? app->ctl.zd : app->setpoint_um;
        g_log_n += 1u;
    }
}

void host_boot(uint32_t now_us)
{
    g_now_us = now_us;
    g_wdt_refreshes = 0u;
    g_bus_errors = 0u;
    g_tx_dropped = 0u;
    g_log_n = 0u;
    (void)abc_hal_init();
    (void)params_boot();
    app_init(&g_app);
    telem_init(&g_telem);
    g_app.hook = log_hook;
}

void host_pass(uint32_t now_us)
{
    g_now_us = now_us;
    app_step(&g_app);
    telem_poll(&g_telem, &g_app);
}

int32_t host_telem(int what)
{
    switch (what) {
    case HOST_TELEM_FRAMES_SENT: return (int32_t)g_telem.frames_sent;
    case HOST_TELEM_RX_FRAMES: return (int32_t)g_telem.rx_frames;
    case HOST_TELEM_REFUSED: return (int32_t)g_telem.rx_refused;
    case HOST_TELEM_ACKS: return (int32_t)g_telem.acks_sent;
    case HOST_TELEM_DROPPED: return (int32_t)g_telem.bytes_dropped;
    default: return g_app.armed ? 1 : 0;
    }
}

void host_set_setpoint(int32_t setpoint_um)
{
    app_set_setpoint(&g_app, setpoint_um);
}

void host_set_armed(int armed)
{
    g_app.armed = armed != 0;
}

int host_param_set(uint32_t idx, float value)
{
    return params_set(&g_app.ctl, idx, value, gcs_thruster_idle(&g_app));
}

float host_param_get(uint32_t idx)
{
    return params_get(&g_app.ctl, idx);
}

int host_param_ok(uint32_t idx)
{
    return params_check(idx, params_get(&g_app.ctl, idx)) == 0;
}

uint32_t host_param_count(void)
{
    return PARAMS_COUNT;
}

/* CTL_*: the raw field (Q-format integer; float32 variant: truncated to an integer) */
int32_t host_get(int what)
{
    switch (what) {
    case HOST_MODE: return (int32_t)g_app.mode;
    case HOST_PWM: return (int32_t)g_pwm_us;
    case HOST_DEPTH_UM: return g_app.depth_um;
    case HOST_SETPOINT_UM: return g_app.setpoint_um;
    case HOST_FAULT_FLAGS: return (int32_t)g_app.fault_flags;
    case HOST_FAULT_NOW: return (int32_t)g_app.fault_now;
    case HOST_FAULTS: return (int32_t)g_app.faults;
    case HOST_CONTROL_STEPS: return (int32_t)g_app.control_steps;
    case HOST_SAT_EVENTS: return (int32_t)g_app.ctl.sat_events;
    case HOST_WDT_REFRESHES: return (int32_t)g_wdt_refreshes;
    case HOST_SENSOR_ERRORS: return (int32_t)g_app.sensor.err_count[0];
    case HOST_SENSOR_RESETS: return (int32_t)g_app.sensor.reset_count;
    case HOST_SENSOR_LAST_ERROR: return (int32_t)g_app.sensor.last_error;
    case HOST_CTL_U: return (int32_t)g_app.ctl.u;
    case HOST_CTL_S: return abc_law_host_s(&g_app.ctl);          /* 0 for a law without s (abc_law.h) */
    case HOST_CTL_S_EPS: return abc_law_host_s_eps(&g_app.ctl);
    case HOST_CTL_DM: return abc_law_host_dm(&g_app.ctl);
    case HOST_CTL_STARTED: return g_app.ctl.started;
    case HOST_PRESSURE_PA: return g_app.pressure_pa;
    case HOST_TEMP_CENTI_C: return g_app.temp_centi_c;
    case HOST_PASSES: return (int32_t)g_app.passes;
    case HOST_UART_BAUD: return (int32_t)APP_UART_BAUD;  /* the host port has no line; the rate it was built for */
    case HOST_GATE_REJECTED: return (int32_t)g_app.gate.rejected;
    case HOST_GATE_ACCEPTED: return (int32_t)g_app.gate.accepted;
    case HOST_GATE_RUN: return (int32_t)g_app.gate.run;
    case HOST_GATE_INNOV_UM: return g_app.gate.last_innov_um;
    case HOST_GATE_BAND_UM: return g_app.gate.last_band_um;
    case HOST_BUS_RETRIES: return (int32_t)g_app.sensor.bus_retries;
    case HOST_BUS_GIVEUPS: return (int32_t)g_app.bus_giveups;
    case HOST_BUS_FAILED_PERIODS: return (int32_t)g_app.bus_failed_periods;
    case HOST_PROM_CHECK: return (int32_t)g_app.sensor.prom_check;
    case HOST_DEPTH_HOLD: return g_app.depth_hold ? 1 : 0;
    case HOST_TELEM_PERIOD_US: return (int32_t)APP_RT(telem_period_us);
    case HOST_GATE_NOISE_UM: return (int32_t)APP_RT(gate_noise_um);
    case HOST_ARMING_US: return (int32_t)APP_RT(arming_us);
    case HOST_CAL_ACTIVE: return calib_active(&g_app.cal) ? 1 : 0;
    case HOST_CAL_ENTRY: return (int32_t)g_app.cal.entry;
    case HOST_CAL_RECOVERING: return g_app.cal.recovering ? 1 : 0;
    case HOST_CAL_REASON: return (int32_t)g_app.cal.reason;
    case HOST_CAL_RUNS: return (int32_t)g_app.cal.runs;
    case HOST_CAL_GCS_HB_US: return g_app.cal.have_gcs_hb ? (int32_t)g_app.cal.t_gcs_hb_us : -1;
    case HOST_CAL_RECOVERIES: return (int32_t)g_app.cal.recoveries;
    default: return 0;
    }
}

/* the law's k-th state (abc_law.h: its declared order; fixed point: the Q-format integer, float32: the bit
   pattern), 0 past the last; host_law_n_states() of them */
int32_t host_law_state(uint32_t k)
{
    return abc_law_host_state(&g_app.ctl, k);
}

uint32_t host_law_n_states(void)
{
    return ABC_LAW_N_STATES;
}

uint32_t host_log_take(int32_t *depth_um, int32_t *pwm_us, uint32_t *time_us, int32_t *setpoint_um, uint32_t max)
{
    uint32_t i, n = g_log_n < max ? g_log_n : max;
    for (i = 0u; i < n; ++i) {
        depth_um[i] = g_log_depth[i];
        pwm_us[i] = g_log_pwm[i];
        time_us[i] = g_log_time[i];
        setpoint_um[i] = g_log_sp[i];
    }
    for (i = n; i < g_log_n; ++i) {
        g_log_depth[i - n] = g_log_depth[i];
        g_log_pwm[i - n] = g_log_pwm[i];
        g_log_time[i - n] = g_log_time[i];
        g_log_sp[i - n] = g_log_sp[i];
    }
    g_log_n -= n;
    return n;
}

uint32_t host_uart_take(uint8_t *buf, uint32_t max)
{
    uint32_t i, n = g_tx_len < max ? g_tx_len : max;
    for (i = 0u; i < n; ++i) {
        buf[i] = g_tx[i];
    }
    for (i = n; i < g_tx_len; ++i) {
        g_tx[i - n] = g_tx[i];
    }
    g_tx_len -= n;
    return n;
}

uint32_t host_uart_give(const uint8_t *buf, uint32_t n)
{
    uint32_t i;
    for (i = 0u; i < n; ++i) {
        uint32_t next = (g_rx_head + 1u) % HOST_UART_BUF;
        if (next == g_rx_tail) {
            return i;
        }
        g_rx[g_rx_head] = buf[i];
        g_rx_head = next;
    }
    return n;
}
