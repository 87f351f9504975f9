/*
 * hal_host.h - the simulator's side of the host port (hal_host.c).
 */
#ifndef HAL_HOST_H
#define HAL_HOST_H

#include <stddef.h>
#include <stdint.h>

#define HOST_UART_BUF 4096u
#define HOST_LOG_MAX 4096u
#define HOST_PARAM_SECTOR_BYTES 16384u   /* the host port's parameter sectors (the board's are 128 KB) */

/* host_get() ids; the simulator reads these names through cffi (codegen/contract.py). */
enum host_get_id {
    HOST_MODE = 0, HOST_PWM, HOST_DEPTH_UM, HOST_SETPOINT_UM, HOST_FAULT_FLAGS, HOST_FAULT_NOW, HOST_FAULTS,
    HOST_CONTROL_STEPS, HOST_SAT_EVENTS, HOST_WDT_REFRESHES, HOST_SENSOR_ERRORS, HOST_SENSOR_RESETS,
    HOST_SENSOR_LAST_ERROR, HOST_CTL_U, HOST_CTL_S, HOST_CTL_S_EPS, HOST_CTL_DM, HOST_CTL_STARTED,
    HOST_PRESSURE_PA, HOST_TEMP_CENTI_C, HOST_PASSES, HOST_UART_BAUD,
    HOST_GATE_REJECTED, HOST_GATE_ACCEPTED, HOST_GATE_RUN, HOST_GATE_INNOV_UM, HOST_GATE_BAND_UM, HOST_BUS_RETRIES,
    HOST_BUS_GIVEUPS, HOST_BUS_FAILED_PERIODS, HOST_PROM_CHECK, HOST_DEPTH_HOLD, HOST_TELEM_PERIOD_US,
    HOST_GATE_NOISE_UM, HOST_ARMING_US,
    HOST_CAL_ACTIVE, HOST_CAL_ENTRY, HOST_CAL_RECOVERING, HOST_CAL_REASON, HOST_CAL_RUNS, HOST_CAL_GCS_HB_US,
    HOST_CAL_RECOVERIES
};

/* host_telem() ids */
enum host_telem_id {
    HOST_TELEM_FRAMES_SENT = 0, HOST_TELEM_RX_FRAMES, HOST_TELEM_REFUSED, HOST_TELEM_ACKS, HOST_TELEM_DROPPED,
    HOST_TELEM_ARMED
};

/* Provided by the Python sensor model (cffi extern "Python+C"): 0 or ABC_BUS_E*. */
int host_i2c_write(uint8_t addr7, const uint8_t *buf, size_t n);
int host_i2c_read(uint8_t addr7, uint8_t *buf, size_t n);

void host_boot(uint32_t now_us);                 /* abc_hal_init + app_init at time now_us */
void host_pass(uint32_t now_us);                 /* one superloop pass at time now_us */
void host_set_setpoint(int32_t setpoint_um);
void host_set_armed(int armed);
int32_t host_get(int what);                      /* HOST_* */
int32_t host_law_state(uint32_t k);
uint32_t host_law_n_states(void);
int32_t host_telem(int what);                    /* HOST_TELEM_* */
uint32_t host_log_take(int32_t *depth_um, int32_t *pwm_us, uint32_t *time_us, int32_t *setpoint_um, uint32_t max);
uint32_t host_uart_take(uint8_t *buf, uint32_t max);
uint32_t host_uart_give(const uint8_t *buf, uint32_t n);
/* the parameter flash as a file (before host_boot; NULL: no file); 0, or -1 for a path too long */
int host_param_file(const char *path);
/* only the next `words` programmed words reach the flash, then the power is cut: nothing more is written
 * until host_param_file (a power cycle) - a test of the log */
void host_param_cut_after(int32_t words);
/* A torn power cut (issue 25, item 5): at the n-th word programmed from now (kind 0) or the n-th erase (kind 1;
 * n from 0, kind < 0: none) the operation is torn - a word gets a random part of the bits it clears (seeded), an
 * erase leaves a prefix erased, then words with random bits set, the rest as it was - and after it nothing
 * reaches the flash until host_param_file (the power cycle). host_param_stat(102) is 1 once it happened. */
void host_param_cut(int32_t kind, int32_t n, uint32_t seed);
/* the parameter sectors' size (before host_param_file; 64 .. HOST_PARAM_SECTOR_BYTES, a multiple of 4): a smaller
 * log rolls over sooner (power-cut tests); 0, or -1 when refused */
int host_param_sector_bytes(uint32_t bytes);
/* params_stat() ids (params.h), and 100: erases, 101: program operations of the port, 102: the torn cut
 * happened, 103/104: the signing floor in force (params_sign_ts, signed builds) */
uint32_t host_param_stat(int what);
int host_param_set(uint32_t idx, float value);
float host_param_get(uint32_t idx);
/* 1 when the value in force of idx is one params_set would take (its box, the rules): the fuzzer's invariant */
int host_param_ok(uint32_t idx);
uint32_t host_param_count(void);

#endif /* HAL_HOST_H */
