/*
 * board.c - board bring-up order, shared helpers (RCC enable, GPIO, NVIC, delay), counters.
 */
#include "board.h"
#include "board_periph.h"

volatile board_diag_t g_board_diag;

void board_rcc_enable(volatile uint32_t *enr, uint32_t bits)
{
    uint32_t reg = *enr;
    reg |= bits;
    *enr = reg;
    (void)*enr;   /* read back: the peripheral clock is on before the next access */
}

void board_gpio_setup(uint32_t port, uint32_t pin, uint32_t mode, uint32_t otype, uint32_t speed,
                      uint32_t pupd, uint32_t af)
{
    uint32_t base = GPIO_BASE(port);
    uint32_t reg;

    board_rcc_enable(&RCC_AHB1ENR, RCC_AHB1ENR_GPIOEN(port));

    /* Alternate function before the mode, so the pin never drives a wrong function. */
    if (mode == GPIO_MODE_AF) {
        if (pin < 8u) {
            reg = GPIO_AFRL(base);
            reg &= ~GPIO_AFR_MASK(pin);
            reg |= GPIO_AFR(pin, af);
            GPIO_AFRL(base) = reg;
        } else {
            reg = GPIO_AFRH(base);
            reg &= ~GPIO_AFR_MASK(pin);
            reg |= GPIO_AFR(pin, af);
            GPIO_AFRH(base) = reg;
        }
    }

    reg = GPIO_OTYPER(base);
    reg &= ~(1u << pin);
    reg |= (otype & 1u) << pin;
    GPIO_OTYPER(base) = reg;

    reg = GPIO_OSPEEDR(base);
    reg &= ~GPIO_MODE_MASK(pin);
    reg |= GPIO_MODE(pin, speed);
    GPIO_OSPEEDR(base) = reg;

    reg = GPIO_PUPDR(base);
    reg &= ~GPIO_MODE_MASK(pin);
    reg |= GPIO_MODE(pin, pupd);
    GPIO_PUPDR(base) = reg;

    reg = GPIO_MODER(base);
    reg &= ~GPIO_MODE_MASK(pin);
    reg |= GPIO_MODE(pin, mode);
    GPIO_MODER(base) = reg;
}

void board_nvic_enable(uint32_t irq, uint32_t prio)
{
    NVIC_IPR(irq) = (uint8_t)((prio & 0xFu) << (8u - NVIC_PRIO_BITS));
    NVIC_ICPR(irq / 32u) = 1u << (irq % 32u);
    NVIC_ISER(irq / 32u) = 1u << (irq % 32u);
}

void board_delay_us(uint32_t us)
{
    uint32_t start = board_micros();
    /* Backstop if the timer is not running: a poll takes at least one core cycle. */
    uint32_t polls_max = us * (board_clocks()->hclk_hz / 1000000u) + 1u;
    uint32_t polls;

    for (polls = 0u; polls < polls_max; polls++) {
        if ((uint32_t)(board_micros() - start) >= us) {
            break;
        }
    }
}

void board_diag(board_diag_t *out)
{
    out->clock_status = g_board_diag.clock_status;
    out->init_errors = g_board_diag.init_errors;
    out->reset_flags = g_board_diag.reset_flags;
    out->watchdog_resets = g_board_diag.watchdog_resets;
    out->pwm_us = g_board_diag.pwm_us;
    out->pwm_clamped = g_board_diag.pwm_clamped;
    out->uart_tx_dropped = g_board_diag.uart_tx_dropped;
    out->uart_rx_dropped = g_board_diag.uart_rx_dropped;
    out->uart_rx_errors = g_board_diag.uart_rx_errors;
    out->i2c_nack = g_board_diag.i2c_nack;
    out->i2c_timeout = g_board_diag.i2c_timeout;
    out->i2c_bus_error = g_board_diag.i2c_bus_error;
    out->i2c_recoveries = g_board_diag.i2c_recoveries;
    out->uart_tx_frames_dropped = g_board_diag.uart_tx_frames_dropped;
    out->pwm_held = g_board_diag.pwm_held;
    out->fault_cause = g_board_diag.fault_cause;
    out->fault_resets = g_board_diag.fault_resets;
    out->fault_cfsr = g_board_diag.fault_cfsr;
}

/* Watchdog resets since the last power-on or brown-out reset, kept across resets in CCM RAM:
 * .ccmram is NOLOAD, and startup.c zeroes only .bss (the CCM data RAM clock is on from reset,
 * RM0090 §6.3.10 RCC_AHB1ENR CCMDATARAMEN). A magic word and a check word tell a kept record
 * from the undefined contents after power-on. The fault handlers (board_fault_reset) leave the
 * cause of their reset there too. */
#define RESET_LOG_MAGIC 0xABCD1F10u
typedef struct {
    uint32_t magic;
    uint32_t watchdog_resets;
    uint32_t fault_resets;
    uint32_t fault_cause;     /* BOARD_FAULT_* of the reset being made, 0 once reported */
    uint32_t fault_cfsr;
    uint32_t check;
} reset_log_t;
static reset_log_t s_reset_log __attribute__((section(".ccmram")));

static uint32_t reset_log_check(void)
{
    return RESET_LOG_MAGIC ^ s_reset_log.watchdog_resets ^ (s_reset_log.fault_resets << 8) ^
           (s_reset_log.fault_cause << 16) ^ s_reset_log.fault_cfsr;
}

static void read_reset_log(uint32_t reset_flags)
{
    if ((reset_flags & (RCC_CSR_PORRSTF | RCC_CSR_BORRSTF)) != 0u || s_reset_log.magic != RESET_LOG_MAGIC ||
        s_reset_log.check != reset_log_check()) {
        s_reset_log.magic = RESET_LOG_MAGIC;
        s_reset_log.watchdog_resets = 0u;
        s_reset_log.fault_resets = 0u;
        s_reset_log.fault_cause = 0u;
        s_reset_log.fault_cfsr = 0u;
    }
    if ((reset_flags & RCC_CSR_IWDGRSTF) != 0u) {
        s_reset_log.watchdog_resets += 1u;
    }
    /* a cause counts for the software reset that board_fault_reset made, once */
    g_board_diag.fault_cause = ((reset_flags & RCC_CSR_SFTRSTF) != 0u) ? s_reset_log.fault_cause : 0u;
    g_board_diag.fault_cfsr = s_reset_log.fault_cfsr;
    s_reset_log.fault_cause = 0u;
    s_reset_log.check = reset_log_check();
    g_board_diag.watchdog_resets = s_reset_log.watchdog_resets;
    g_board_diag.fault_resets = s_reset_log.fault_resets;
}

void board_fault_reset(uint32_t cause)
{
    board_pwm_failsafe();
    board_pwm_quiet();        /* the pulse in progress ends before the reset (at most 1.6 ms), the pin low */
    if (s_reset_log.magic == RESET_LOG_MAGIC && s_reset_log.check == reset_log_check()) {
        s_reset_log.fault_resets += 1u;
    } else {
        s_reset_log.magic = RESET_LOG_MAGIC;
        s_reset_log.watchdog_resets = 0u;
        s_reset_log.fault_resets = 1u;
    }
    s_reset_log.fault_cause = cause;
    s_reset_log.fault_cfsr = SCB_CFSR;
    s_reset_log.check = reset_log_check();
    cpu_dsb();
    SCB_AIRCR = SCB_AIRCR_VECTKEY | SCB_AIRCR_SYSRESETREQ;   /* priority grouping 0 is kept */
    cpu_dsb();
    for (;;) {
        /* the reset is on its way (or the watchdog's) */
    }
}

int board_init(void)
{
    uint32_t reg;
    uint32_t errors = 0u;
    board_clock_status_t clk;

    /* Why did we reset? Keep the flags (watchdog, pin, power-on, ...), then clear them. */
    g_board_diag.reset_flags = RCC_CSR & 0xFF000000u;
    read_reset_log(g_board_diag.reset_flags);
    reg = RCC_CSR;
    reg |= RCC_CSR_RMVF;
    RCC_CSR = reg;

    clk = board_clock_init();
    g_board_diag.clock_status = (int)clk;
    if (clk != BOARD_CLOCK_OK) {
        errors |= BOARD_INIT_ERR_CLOCK;           /* on HSI: the ESC is held (pwm.c) */
    }

    if (board_time_init() != 0) {
        errors |= BOARD_INIT_ERR_TIME;
    }
    if (board_pwm_init() != 0) {
        errors |= BOARD_INIT_ERR_PWM;
    }
    if (board_i2c_init() != 0) {
        errors |= BOARD_INIT_ERR_I2C;
    }
    if (board_uart_init() != 0) {
        errors |= BOARD_INIT_ERR_UART;
    }
    (void)board_flash_map_init();                 /* an unknown map: no parameter log (ABC_HAL_FLAG_PARAM_MAP) */
    if (board_flash_bor_init() < 0) {
        errors |= BOARD_INIT_ERR_BOR;
    }
    if (board_watchdog_start() != 0) {
        errors |= BOARD_INIT_ERR_IWDG;
    }
    g_board_diag.init_errors = errors;

    if (clk != BOARD_CLOCK_OK) {
        return (int)clk;
    }
    return (errors != 0u) ? BOARD_INIT_EPERIPH : 0;
}
