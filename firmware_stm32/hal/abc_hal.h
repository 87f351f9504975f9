/*
 * abc_hal.h - the narrow hardware interface of the portable application.
 *
 * The application (superloop, MS5837 driver, estimator, controller, telemetry) reaches the
 * hardware only through these functions. Each port implements all of them:
 *   - STM32F429 board: firmware_stm32/board/hal_stm32.c (over board.h, the only register code);
 *   - host port: the same contracts against the simulated plant.
 * C99, no register headers, no dynamic memory. Time is unsigned and wraps: compare with
 * unsigned differences, (uint32_t)(now - then) >= period.
 */
#ifndef ABC_HAL_H
#define ABC_HAL_H

#include <stddef.h>
#include <stdint.h>

#include "abc_bus.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The ESC pulse that stops the thruster is the profile's (APP_PWM_NEUTRAL_US, abc_app_config.h);
 * each port outputs it from abc_hal_init until the first write. */

/* abc_hal_status_t.flags */
#define ABC_HAL_FLAG_WATCHDOG_RESET (1u << 0)  /* the last reset came from the watchdog      */
#define ABC_HAL_FLAG_CLOCK_FALLBACK (1u << 1)  /* running on a backup clock (STM32: HSI)     */
#define ABC_HAL_FLAG_INIT_ERROR     (1u << 2)  /* a peripheral failed to initialise          */
#define ABC_HAL_FLAG_FAULT_RESET    (1u << 3)  /* the last reset was made by a fault handler
                                                * (STM32: stack guard, HardFault, clock security) */
#define ABC_HAL_FLAG_PARAM_MAP      (1u << 4)  /* no parameter flash: the part's flash map is
                                                * unknown (STM32: F_SIZE, DB1M), nothing stored */

typedef struct {
    uint32_t flags;            /* ABC_HAL_FLAG_*                                        */
    uint32_t uart_tx_dropped;  /* bytes abc_hal_uart_write could not queue, since init  */
    uint32_t uart_rx_dropped;  /* received bytes lost (buffer full, overrun), since init */
    uint32_t bus_errors;       /* I2C transfers that returned an error, since init      */
    uint32_t bus_recoveries;   /* I2C bus recoveries run, since init                    */
    uint32_t watchdog_resets;  /* watchdog resets since the last power-on               */
    uint16_t pwm_us;           /* ESC pulse being output, us                            */
} abc_hal_status_t;

/* Bring the hardware up, ESC at neutral, watchdog running; 0, or < 0 when degraded but usable
 * (see abc_hal_status). Call once, first. */
int abc_hal_init(void);

/* Microseconds since init; monotonic, wraps every 2^32 us (71.6 min). Any context. */
uint32_t abc_hal_micros(void);

/* Milliseconds since init; monotonic, wraps every 2^32 ms (49.7 days). Any context. */
uint32_t abc_hal_millis(void);

/* Set the ESC pulse from the next PWM frame on, clamped by the port to its safe band; returns
 * the pulse that will be output, us. Main loop only. */
uint16_t abc_hal_pwm_write_us(uint16_t us);

/* Queue n bytes for the telemetry link without blocking; returns how many were queued (the
 * rest are dropped and counted). Main loop only. */
size_t abc_hal_uart_write(const uint8_t *buf, size_t n);

/* Move up to max received bytes into buf without blocking; returns how many. Main loop only. */
size_t abc_hal_uart_read(uint8_t *buf, size_t max);

/* Reload the watchdog. The superloop only, once per pass; never from an interrupt or a wait. */
void abc_hal_watchdog_refresh(void);

/* The pressure sensor's I2C bus (abc_bus.h contract: bounded, 0 or ABC_BUS_E*); never NULL. */
const abc_bus_t *abc_hal_i2c_bus(void);

/* Copy the port's health counters into *out. Main loop only. */
void abc_hal_status(abc_hal_status_t *out);

/* Nothing left to do in this pass: sleep until the next interrupt (STM32: WFI; the SysTick
 * interrupt bounds the sleep to one tick, 1 ms). Returns at once when an interrupt is already
 * pending; never blocks forever while the port's time base runs. The host port returns at once
 * (its time is set by the simulator). Main loop only, once per pass, after the work. */
void abc_hal_idle(void);

/* ---- parameter storage: ABC_HAL_PARAM_SECTORS erasable sectors kept apart from the code ----
 * STM32F429: two 128 KB flash sectors chosen from the part's flash map, in bank 2 where there is one
 * (board.h), outside the image's region in the linker script; a size of 0 when the map is unknown
 * (every access refuses, ABC_HAL_FLAG_PARAM_MAP); host port: a file. Main loop only. */
#define ABC_HAL_PARAM_SECTORS 2u

/* Bytes per sector (a multiple of 4). */
uint32_t abc_hal_param_sector_size(void);

/* Copy n bytes at byte offset off of sector s into buf; 0, or < 0 when out of range. */
int abc_hal_param_read(uint32_t s, uint32_t off, void *buf, uint32_t n);

/* Start erasing sector s (every byte 0xFF); 0 when started, < 0 when refused (or an erase runs). It is
 * over when abc_hal_param_busy() no longer returns 1. STM32: 1-2 s for 128 KB; in a bank of its own the
 * code runs on meanwhile, in the code's bank the core stalls until it ends (the port keeps the watchdog
 * from firing); host port: done at once. Nothing else may touch the sectors until it is over. */
int abc_hal_param_erase(uint32_t s);

/* 1 while an erase runs; 0 when none does (it ended well, or none was started); < 0 once, when the
 * erase that just ended failed. Polls the flash and ends the erase (lock, caches); main loop only. */
int abc_hal_param_busy(void);

/* Program n 32-bit words at byte offset off (a multiple of 4) of sector s, in order, into erased
 * flash; 0, or < 0 on a flash error. */
int abc_hal_param_program(uint32_t s, uint32_t off, const uint32_t *words, uint32_t n);

/* The chip's 96-bit unique id (STM32: the factory-programmed UID, RM0090 39.1), as 12 bytes. */
void abc_hal_unique_id(uint8_t out[12]);

#ifdef __cplusplus
}
#endif

#endif /* ABC_HAL_H */
