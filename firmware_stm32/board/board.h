/*
 * board.h - STM32F429 board support: clock, time base, ESC PWM, I2C master, USART, watchdog.
 *
 * The only code that touches registers lives behind this header (the .c files of firmware_stm32/board).
 * The portable application does not include it: it uses firmware_stm32/hal/abc_hal.h, which
 * the board implements in hal_stm32.c. Pins, rates and instances: board_config.h.
 * Each function states when it may be called; none blocks without a bound.
 */
#ifndef BOARD_H
#define BOARD_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "abc_bus.h"
#include "board_calc.h"
#include "board_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- Whole board ---------------------------------------------------------------------------- */

/* Bits of board_diag_t.init_errors: a peripheral whose init failed is left disabled. */
#define BOARD_INIT_ERR_TIME     (1u << 0)   /* SysTick or the microsecond timer */
#define BOARD_INIT_ERR_PWM      (1u << 2)
#define BOARD_INIT_ERR_I2C      (1u << 3)
#define BOARD_INIT_ERR_UART     (1u << 4)
#define BOARD_INIT_ERR_IWDG     (1u << 5)
#define BOARD_INIT_ERR_BOR      (1u << 7)   /* BOR level 3 not set: the parameter log is
                                             * not written (flash.c)                    */
#define BOARD_INIT_ERR_CLOCK    (1u << 6)   /* the HSE/PLL did not come up: running on HSI,
                                             * ESC output held (no control on HSI, pwm.c) */

/* Why the last reset was made by the board itself (board_fault_reset; board_diag.fault_cause). */
#define BOARD_FAULT_NONE        0u
#define BOARD_FAULT_STACK       1u          /* MemManage: the stack ran into its MPU guard      */
#define BOARD_FAULT_HARD        2u          /* HardFault (any fault escalated to it)            */
#define BOARD_FAULT_CSS         3u          /* clock security system: the HSE failed (NMI)      */
#define BOARD_FAULT_NMI         4u          /* an NMI with no CSS flag                          */

/* board_init result when the clock came up but a peripheral did not (see init_errors). */
#define BOARD_INIT_EPERIPH      (-16)

/* Bring the board up in order: reset cause, clock, SysTick, microsecond timer, PWM at neutral,
 * I2C, USART, then the watchdog. Returns 0, a BOARD_CLOCK_FALLBACK_* code (running on HSI
 * 16 MHz, everything else still set up for that clock), or BOARD_INIT_EPERIPH. Call once. */
int board_init(void);

/* Counters and state for telemetry and bring-up. */
typedef struct {
    int      clock_status;      /* board_clock_init result                                */
    uint32_t init_errors;       /* BOARD_INIT_ERR_* bits                                  */
    uint32_t reset_flags;       /* RCC_CSR bits 31:24 as found at init (RCC_CSR_*RSTF)    */
    uint32_t watchdog_resets;   /* watchdog resets since the last power-on (kept in CCM RAM) */
    uint16_t pwm_us;            /* pulse being output, us                                 */
    uint32_t pwm_clamped;       /* board_pwm_write_us requests outside the band           */
    uint32_t uart_tx_dropped;   /* bytes board_uart_write could not queue                 */
    uint32_t uart_rx_dropped;   /* received bytes lost: RX ring full or hardware overrun  */
    uint32_t uart_rx_errors;    /* framing, noise or parity errors seen                   */
    uint32_t i2c_nack;          /* transfers ended by ABC_BUS_ENACK                       */
    uint32_t i2c_timeout;       /* transfers ended by ABC_BUS_ETIMEOUT                    */
    uint32_t i2c_bus_error;     /* transfers ended by ABC_BUS_EBUS                        */
    uint32_t i2c_recoveries;    /* bus recoveries run (SCL pulses, STOP, re-init)         */
    uint32_t uart_tx_frames_dropped; /* board_uart_write calls dropped whole (frames)      */
    uint32_t pwm_held;          /* board_pwm_write_us requests not output: ESC held (HSI)  */
    uint32_t fault_cause;       /* BOARD_FAULT_* of the fault that made this reset, or 0  */
    uint32_t fault_resets;      /* resets made by board_fault_reset since power-on (CCM)  */
    uint32_t fault_cfsr;        /* SCB_CFSR saved by that fault handler                   */
} board_diag_t;

/* Copy the board's counters into *out; any time, from the main loop. */
void board_diag(board_diag_t *out);

/* ---- Clock (clock.c) ------------------------------------------------------------------------ */

typedef enum {
    BOARD_CLOCK_OK               = 0,   /* PLL 180 MHz from HSE, over-drive on           */
    BOARD_CLOCK_FALLBACK_CONFIG  = -1,  /* board_config.h asks for an impossible PLL/tree */
    BOARD_CLOCK_FALLBACK_HSE     = -2,  /* HSERDY did not come                            */
    BOARD_CLOCK_FALLBACK_ODRDY   = -3,  /* over-drive ready did not come                  */
    BOARD_CLOCK_FALLBACK_ODSWRDY = -4,  /* over-drive switch ready did not come           */
    BOARD_CLOCK_FALLBACK_PLL     = -5,  /* PLLRDY did not come                            */
    BOARD_CLOCK_FALLBACK_FLASH   = -6,  /* flash latency did not read back                */
    BOARD_CLOCK_FALLBACK_SWITCH  = -7,  /* SWS did not report the PLL                     */
    BOARD_CLOCK_FALLBACK_HSE_FREQ = -8  /* the crystal is not BOARD_HSE_HZ (against HSI)  */
} board_clock_status_t;

/* Run SYSCLK at BOARD_SYSCLK_HZ from the PLL on HSE (voltage scale 1, over-drive, flash wait
 * states, AHB/APB dividers), every wait bounded by BOARD_CLOCK_WAIT_LOOPS polls. On any failure
 * the board runs on HSI 16 MHz with all dividers 1 and the code says which step failed.
 * Call first, with interrupts off or none enabled. */
board_clock_status_t board_clock_init(void);

/* true when SYSCLK runs from the HSE crystal (board_clock_init succeeded and no CSS event). */
bool board_clock_on_hse(void);

/* NMI: the clock security system (CSSON) found the HSE stopped; the hardware has switched SYSCLK
 * to HSI (RM0090 6.2.7). The handler holds the ESC line low and resets through board_fault_reset
 * (the next boot comes up on HSI, ESC held, flags set). */
void NMI_Handler(void);

/* The clock frequencies in force (after board_clock_init: the real ones, fallback or not). */
const board_clocks_t *board_clocks(void);

/* ---- Time (systick.c) ----------------------------------------------------------------------- */

/* Start SysTick at BOARD_SYSTICK_HZ and the free-running 32-bit 1 MHz timer; 0 or -1. */
int board_time_init(void);

/* Milliseconds since board_time_init, from the SysTick interrupt; wraps after 49.7 days. */
uint32_t board_millis(void);

/* Microseconds since board_time_init from the 32-bit timer; wraps after 71.6 minutes
 * (use unsigned differences). Any context. */
uint32_t board_micros(void);

/* ---- ESC PWM (pwm.c) ------------------------------------------------------------------------ */

/* Configure the PWM timer (1 us tick, BOARD_PWM_FRAME_HZ frame) and pin, output neutral;
 * 0, or -1 when the timer clock cannot make a 1 us tick exactly (nothing is output then). */
int board_pwm_init(void);

/* Set the pulse from the next frame on: us clamped to [BOARD_PWM_MIN_US, BOARD_PWM_MAX_US];
 * returns the pulse that will be output. Main loop only. */
uint16_t board_pwm_write_us(uint16_t us);

/* Force the neutral pulse; safe from a fault handler (a few register writes, no stack). */
void board_pwm_failsafe(void);

/* Drive the ESC pin low as a GPIO output (no pulses: the ESC sees signal loss and stops), the
 * neutral-safe state that needs no clock; from the first instructions (startup.c), on HSI, on a
 * clock failure. Uses no RAM. */
void board_pwm_hold_low(void);

/* Before a reset: wait (bounded, at most 1.6 ms) until the pulse in progress has ended, then
 * board_pwm_hold_low, so a reset never cuts a pulse short. Registers only (fault handlers). */
void board_pwm_quiet(void);

/* ---- I2C master (i2c.c) --------------------------------------------------------------------- */

/* Configure the pins and the I2C peripheral at BOARD_I2C_SPEED_HZ, recovering a stuck bus
 * first; 0, or -1 when PCLK1 cannot make that speed. Needs board_time_init (timeouts). */
int board_i2c_init(void);

/* abc_bus_t write/read (abc_bus.h contracts): one transfer, 0 or ABC_BUS_E*; each flag wait
 * bounded by BOARD_I2C_FLAG_TIMEOUT_US; a timeout or a stuck bus triggers a bus recovery
 * before returning. n == 0 or a NULL buffer gives ABC_BUS_EBUS. Main loop only. */
int board_i2c_write(void *ctx, uint8_t addr7, const uint8_t *buf, size_t n);
int board_i2c_read(void *ctx, uint8_t addr7, uint8_t *buf, size_t n);

/* The bus above as an abc_bus_t, for the MS5837 driver. */
const abc_bus_t *board_i2c_bus(void);

/* ---- USART (uart.c) ------------------------------------------------------------------------- */

/* Configure the pins and USART at BOARD_UART_BAUD 8N1, TX and RX interrupt-driven through
 * ring buffers; 0, or -1 when the APB clock cannot make the baud rate. */
int board_uart_init(void);

/* Queue n bytes (one frame) for sending and return at once: n when they all fit, else 0 and
 * nothing queued, counted as one frame (uart_tx_frames_dropped) and n bytes (uart_tx_dropped).
 * Main loop only (single producer). */
size_t board_uart_write(const uint8_t *buf, size_t n);

/* Move up to max received bytes into buf; returns how many (0 when none). Main loop only. */
size_t board_uart_read(uint8_t *buf, size_t max);

/* ---- Watchdog (iwdg.c) ---------------------------------------------------------------------- */

/* Start the independent watchdog with BOARD_IWDG_TIMEOUT_MS (nominal, at BOARD_LSI_HZ); once
 * started it cannot be stopped. 0, or -1 if the registers did not take the values in time. */
int board_watchdog_start(void);

/* true when the option byte WDG_SW is 0: the IWDG runs from reset (RM0090 3.7.1, 21.3). */
bool board_watchdog_hw_option(void);

/* Reload the watchdog. Call from the superloop only, once per pass, never from an interrupt. */
void board_watchdog_refresh(void);

/* Lengthen the watchdog's timeout to about 33 s (PR /256, RLR 0xFFF) for a flash erase, which stalls
 * every fetch from flash (code and vectors) for up to seconds; board_watchdog_start() restores it. */
void board_watchdog_stretch(void);

/* Parameter flash (flash.c): two sectors of BOARD_PARAM_SECTOR_BYTES chosen at boot from the part's
 * flash map (F_SIZE and FLASH_OPTCR.DB1M, RM0090 3.3 tables 5-7, 39.2), in bank 2 where there is one:
 *   1 MB, DB1M = 0 (one bank):  sectors 10, 11 at 0x080C0000 (SNB 10, 11), the code's bank;
 *   1 MB, DB1M = 1 (two banks): sectors 18, 19 at 0x080C0000 (SNB 22, 23), bank 2;
 *   2 MB (two banks):           sectors 22, 23 at 0x081C0000 (SNB 26, 27), bank 2.
 * Any other map: none (board_flash_map() is NULL, every log access refuses). The image stays in the first
 * 512 KB (the linker script): bank 1 on every map. Erase and program: unlock (FLASH_KEYR), x32, wait BSY,
 * check and clear the SR errors, lock again. 0 or -1. */
#define BOARD_PARAM_SECTOR_BYTES (128u * 1024u)
#define BOARD_PARAM_SECTORS 2u
typedef struct {
    uint32_t base;              /* address of the first sector (the second follows it)        */
    uint8_t  snb[BOARD_PARAM_SECTORS];  /* their FLASH_CR.SNB codes                          */
    uint8_t  own_bank;          /* 1: in a bank of their own (the code runs during an erase)  */
} board_flash_map_t;
/* Read F_SIZE and DB1M and choose the sectors (board_init); 0, or -1 for an unknown map. */
int board_flash_map_init(void);
/* The map board_flash_map_init found, or NULL when it is unknown (the log is refused). */
const board_flash_map_t *board_flash_map(void);
/* Start erasing sector s (0 or 1) of the map and return: 0, or -1 (no map, an erase already running,
 * unlock refused). In the code's bank the core stalls from its next fetch until the erase ends (the
 * watchdog is lengthened first and restored by board_flash_poll); in bank 2 the code runs on. */
int board_flash_erase_start(uint32_t s);
/* 1 while the erase runs; then once 0 (or -1 on a flash error) as it is ended (lock, cache reset, the
 * watchdog's timeout again); 0 with none running. Main loop. */
int board_flash_poll(void);
/* Program words (refused while an erase runs): 0 or -1. */
int board_flash_program(uint32_t addr, const uint32_t *words, uint32_t n);

/* Brown-out reset level 3 (option bytes, RM0090 3.7.2) programmed when not set; from board_init.
 * 0 already set, 1 written now, -1 failed (board_flash_* then refuse every write). */
int board_flash_bor_init(void);

/* ---- Faults (board.c) ----------------------------------------------------------------------- */

/* From a fault handler on a fresh stack: ESC to neutral, the cause and SCB_CFSR into the CCM
 * reset record, then a system reset (SYSRESETREQ). Never returns. */
void board_fault_reset(uint32_t cause) __attribute__((noreturn));

#ifdef __cplusplus
}
#endif

#endif /* BOARD_H */
