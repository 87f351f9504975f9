/*
 * hal_stm32.c - abc_hal.h implemented by the STM32F429 board layer (one-line wrappers).
 */
#include "abc_hal.h"
#include "board.h"
#include "stm32f429_regs.h"

#ifdef ABC_APP_SETTINGS
/* What the profile put into this image, readable from the ELF (tests read it back). */
typedef struct {
    uint32_t layout, pwm_neutral_us, pwm_min_us, pwm_max_us, pwm_frame_hz, uart_baud;
} abc_build_settings_t;
__attribute__((used, section(".abc_build_settings"))) const abc_build_settings_t abc_build_settings = {
    APP_SETTINGS_LAYOUT, BOARD_PWM_NEUTRAL_US, BOARD_PWM_MIN_US, BOARD_PWM_MAX_US, BOARD_PWM_FRAME_HZ, BOARD_UART_BAUD,
};
#endif

int abc_hal_init(void)
{
    return board_init();
}

uint32_t abc_hal_micros(void)
{
    return board_micros();
}

uint32_t abc_hal_millis(void)
{
    return board_millis();
}

uint16_t abc_hal_pwm_write_us(uint16_t us)
{
    return board_pwm_write_us(us);
}

size_t abc_hal_uart_write(const uint8_t *buf, size_t n)
{
    return board_uart_write(buf, n);
}

size_t abc_hal_uart_read(uint8_t *buf, size_t max)
{
    return board_uart_read(buf, max);
}

void abc_hal_idle(void)
{
    /* WFI (ARMv7-M ARM B1.5.18; PM0214 section 2.5): sleep until an interrupt; SysTick wakes it
     * within one tick. A pending interrupt makes it return at once. */
    __asm volatile ("dsb 0xF\n\twfi" ::: "memory");
}

void abc_hal_watchdog_refresh(void)
{
    board_watchdog_refresh();
}

const abc_bus_t *abc_hal_i2c_bus(void)
{
    return board_i2c_bus();
}

void abc_hal_status(abc_hal_status_t *out)
{
    board_diag_t d;

    board_diag(&d);
    out->flags = 0u;
    if ((d.reset_flags & RCC_CSR_IWDGRSTF) != 0u) {
        out->flags |= ABC_HAL_FLAG_WATCHDOG_RESET;
    }
    if (d.clock_status != (int)BOARD_CLOCK_OK) {
        out->flags |= ABC_HAL_FLAG_CLOCK_FALLBACK;
    }
    if (d.init_errors != 0u) {
        out->flags |= ABC_HAL_FLAG_INIT_ERROR;   /* includes BOARD_INIT_ERR_CLOCK: on HSI */
    }
    if (d.fault_cause != BOARD_FAULT_NONE) {
        out->flags |= ABC_HAL_FLAG_FAULT_RESET;
    }
    if (board_flash_map() == (const board_flash_map_t *)0) {
        out->flags |= ABC_HAL_FLAG_PARAM_MAP;
    }
    out->uart_tx_dropped = d.uart_tx_dropped;   /* bytes; frames: board_diag uart_tx_frames_dropped */
    out->uart_rx_dropped = d.uart_rx_dropped;
    out->bus_errors = d.i2c_nack + d.i2c_timeout + d.i2c_bus_error;
    out->bus_recoveries = d.i2c_recoveries;
    out->watchdog_resets = d.watchdog_resets;
    out->pwm_us = d.pwm_us;
}

/* ---- parameter storage: the two sectors of the flash map (board.h, flash.c); none when it is unknown ---- */
uint32_t abc_hal_param_sector_size(void)
{
    return board_flash_map() != (const board_flash_map_t *)0 ? BOARD_PARAM_SECTOR_BYTES : 0u;
}

int abc_hal_param_read(uint32_t s, uint32_t off, void *buf, uint32_t n)
{
    const board_flash_map_t *map = board_flash_map();
    const volatile uint8_t *src;
    uint8_t *dst = (uint8_t *)buf;
    uint32_t i;
    if (map == (const board_flash_map_t *)0 || s >= ABC_HAL_PARAM_SECTORS || off > BOARD_PARAM_SECTOR_BYTES ||
        n > BOARD_PARAM_SECTOR_BYTES - off) {
        return -1;
    }
    src = (const volatile uint8_t *)(map->base + s * BOARD_PARAM_SECTOR_BYTES + off);  /* memory mapped */
    if (((off | n | (uint32_t)(uintptr_t)buf) & 3u) == 0u) {
        const volatile uint32_t *sw = (const volatile uint32_t *)src;   /* aligned: one bus read a word */
        uint32_t *dw = (uint32_t *)buf;
        for (i = 0u; i < n / 4u; ++i) {
            dw[i] = sw[i];
        }
        return 0;
    }
    for (i = 0u; i < n; ++i) {
        dst[i] = src[i];
    }
    return 0;
}

int abc_hal_param_erase(uint32_t s)
{
    if (s >= ABC_HAL_PARAM_SECTORS) {
        return -1;
    }
    return board_flash_erase_start(s);
}

int abc_hal_param_busy(void)
{
    return board_flash_poll();
}

int abc_hal_param_program(uint32_t s, uint32_t off, const uint32_t *words, uint32_t n)
{
    const board_flash_map_t *map = board_flash_map();
    if (map == (const board_flash_map_t *)0 || s >= ABC_HAL_PARAM_SECTORS || (off & 3u) != 0u ||
        off > BOARD_PARAM_SECTOR_BYTES || n > (BOARD_PARAM_SECTOR_BYTES - off) / 4u) {
        return -1;
    }
    return board_flash_program(map->base + s * BOARD_PARAM_SECTOR_BYTES + off, words, n);
}

/* The 96-bit unique device id, factory programmed at 0x1FFF7A10 (RM0090 section 39.1). */
#define UID_BASE 0x1FFF7A10u
void abc_hal_unique_id(uint8_t out[12])
{
    const volatile uint8_t *uid = (const volatile uint8_t *)UID_BASE;
    uint32_t i;
    for (i = 0u; i < 12u; ++i) {
        out[i] = uid[i];
    }
}
