/*
 * i2c.c - polled I2C master (I2C1 on PB8 SCL / PB9 SDA by default) behind abc_bus_t.
 *
 * Transfers follow RM0090 section 27.3.3 (master transmitter, master receiver with the
 * separate sequences for 1, 2 and more than 2 bytes). Each wait on a flag is bounded by
 * BOARD_I2C_FLAG_TIMEOUT_US on board_micros(), with a poll count as a backstop, and also
 * watches AF (-> ABC_BUS_ENACK) and BERR/ARLO (-> ABC_BUS_EBUS). The steps that must not be
 * delayed between two bus events (clear ADDR then STOP for one byte; STOP then read for the
 * last bytes) run with interrupts masked, as ST's errata sheet ES0206 advises. Once STOP is
 * set, CR1 is not written again until the hardware has cleared it (RM0090 27.6.1: a write
 * while STOP is pending can make a second STOP); the 2-byte read clears POS only after that.
 *
 * Bus recovery (after a timeout, a bus error, or a BUSY flag that stays set): the peripheral
 * is disabled, SCL and SDA become open-drain GPIOs, SCL is pulsed up to 9 times until the
 * slave releases SDA, a STOP condition is made by hand, the pins go back to the I2C function
 * and the peripheral is reset (SWRST) and configured again. The same runs at init, so a
 * sensor left mid-byte by an MCU reset does not hold the bus.
 */
#include "board.h"
#include "board_periph.h"

typedef struct {
    bool     configured;     /* board_i2c_init succeeded */
    uint32_t freq;           /* I2C_CR2.FREQ */
    uint32_t ccr;            /* I2C_CCR */
    uint32_t trise;          /* I2C_TRISE */
    uint32_t polls_max;      /* poll backstop of one flag wait */
} i2c_state_t;

static i2c_state_t s_i2c;

static const abc_bus_t s_bus = {
    board_i2c_write,
    board_i2c_read,
    &s_i2c,
};

const abc_bus_t *board_i2c_bus(void)
{
    return &s_bus;
}

/* ---- Pins ------------------------------------------------------------------------------------ */

#define I2C_PUPD ((BOARD_I2C_INTERNAL_PULLUPS != 0) ? GPIO_PUPD_PULLUP : GPIO_PUPD_NONE)

static void pins_as_i2c(void)
{
    board_gpio_setup(BOARD_I2C_SCL_PORT, BOARD_I2C_SCL_PIN, GPIO_MODE_AF, GPIO_OTYPE_OD,
                     GPIO_OSPEED_MEDIUM, I2C_PUPD, BOARD_I2C_AF);
    board_gpio_setup(BOARD_I2C_SDA_PORT, BOARD_I2C_SDA_PIN, GPIO_MODE_AF, GPIO_OTYPE_OD,
                     GPIO_OSPEED_MEDIUM, I2C_PUPD, BOARD_I2C_AF);
}

static void line_release(uint32_t port, uint32_t pin)
{
    GPIO_BSRR(GPIO_BASE(port)) = GPIO_BSRR_BS(pin);     /* open drain: 1 = released */
}

static void line_low(uint32_t port, uint32_t pin)
{
    GPIO_BSRR(GPIO_BASE(port)) = GPIO_BSRR_BR(pin);
}

static bool line_is_high(uint32_t port, uint32_t pin)
{
    return (GPIO_IDR(GPIO_BASE(port)) & (1u << pin)) != 0u;
}

#define SCL_PORT BOARD_I2C_SCL_PORT
#define SCL_PIN  BOARD_I2C_SCL_PIN
#define SDA_PORT BOARD_I2C_SDA_PORT
#define SDA_PIN  BOARD_I2C_SDA_PIN
#define RECOVERY_HALF_PERIOD_US 5u        /* 100 kHz while recovering */
#define RECOVERY_STRETCH_MAX_US 1000u     /* longest wait for a slave stretching SCL */

/* Release SCL and wait (bounded) until it is really high: a slave may stretch the clock. */
static void scl_release_and_wait(void)
{
    uint32_t t;

    line_release(SCL_PORT, SCL_PIN);
    for (t = 0u; t < RECOVERY_STRETCH_MAX_US && !line_is_high(SCL_PORT, SCL_PIN); t++) {
        board_delay_us(1u);
    }
    board_delay_us(RECOVERY_HALF_PERIOD_US);
}

/* ---- Peripheral set-up and recovery ------------------------------------------------------ */

static void peripheral_setup(void)
{
    I2C_CR1(I2C_DEV) = I2C_CR1_SWRST;            /* reset the state machine and flags */
    I2C_CR1(I2C_DEV) = 0u;
    I2C_CR2(I2C_DEV) = I2C_CR2_FREQ(s_i2c.freq); /* no interrupts, no DMA */
    I2C_CCR(I2C_DEV) = s_i2c.ccr;                /* CCR and TRISE only while PE = 0 */
    I2C_TRISE(I2C_DEV) = s_i2c.trise & I2C_TRISE_MASK;
    I2C_CR1(I2C_DEV) = I2C_CR1_PE;
}

/* Free a stuck bus and configure the peripheral from scratch (see the file comment). */
static void bus_recover(void)
{
    uint32_t i;

    I2C_CR1(I2C_DEV) = 0u;                       /* PE off: the pins are ours */

    /* The ports' clocks before the first BSRR write: with the clock off the write is lost
     * (RM0090 §6.3.10), and the pins would come up driving low (found on the virtual board). */
    board_rcc_enable(&RCC_AHB1ENR, RCC_AHB1ENR_GPIOEN(SCL_PORT) | RCC_AHB1ENR_GPIOEN(SDA_PORT));
    line_release(SCL_PORT, SCL_PIN);
    line_release(SDA_PORT, SDA_PIN);
    board_gpio_setup(SCL_PORT, SCL_PIN, GPIO_MODE_OUTPUT, GPIO_OTYPE_OD, GPIO_OSPEED_MEDIUM,
                     I2C_PUPD, 0u);
    board_gpio_setup(SDA_PORT, SDA_PIN, GPIO_MODE_OUTPUT, GPIO_OTYPE_OD, GPIO_OSPEED_MEDIUM,
                     I2C_PUPD, 0u);
    scl_release_and_wait();

    /* Up to 9 clocks: a slave in the middle of a byte shifts it out and then lets SDA go. */
    for (i = 0u; i < 9u && !line_is_high(SDA_PORT, SDA_PIN); i++) {
        line_low(SCL_PORT, SCL_PIN);
        board_delay_us(RECOVERY_HALF_PERIOD_US);
        scl_release_and_wait();
    }

    /* STOP by hand: SDA low while SCL is low, SCL high, then SDA high. */
    line_low(SCL_PORT, SCL_PIN);
    board_delay_us(RECOVERY_HALF_PERIOD_US);
    line_low(SDA_PORT, SDA_PIN);
    board_delay_us(RECOVERY_HALF_PERIOD_US);
    scl_release_and_wait();
    line_release(SDA_PORT, SDA_PIN);
    board_delay_us(RECOVERY_HALF_PERIOD_US);

    pins_as_i2c();
    peripheral_setup();
}

int board_i2c_init(void)
{
    const board_clocks_t *clk = board_clocks();
    uint32_t freq = board_calc_i2c_freq(clk->pclk1_hz);
    uint32_t ccr = board_calc_i2c_ccr(clk->pclk1_hz, BOARD_I2C_SPEED_HZ, BOARD_I2C_FM_DUTY);
    uint32_t trise = board_calc_i2c_trise(clk->pclk1_hz, BOARD_I2C_SPEED_HZ);

    s_i2c.configured = false;
    if (freq == BOARD_CALC_INVALID || ccr == BOARD_CALC_INVALID || trise == BOARD_CALC_INVALID) {
        return -1;
    }
    s_i2c.freq = freq;
    s_i2c.ccr = ccr;
    s_i2c.trise = trise;
    s_i2c.polls_max = BOARD_I2C_FLAG_TIMEOUT_US * (clk->hclk_hz / 1000000u);

    board_rcc_enable(&RCC_APB1ENR, I2C_RCC_EN);
    bus_recover();
    s_i2c.configured = true;
    return 0;
}

/* ---- Flag waits ------------------------------------------------------------------------------ */

/* Wait until SR1 has any bit of flag; 0, ABC_BUS_ENACK (AF), ABC_BUS_EBUS (BERR, ARLO) or
 * ABC_BUS_ETIMEOUT. */
static int wait_sr1(uint32_t flag)
{
    uint32_t start = board_micros();
    uint32_t polls;

    for (polls = 0u; polls < s_i2c.polls_max; polls++) {
        uint32_t sr1 = I2C_SR1(I2C_DEV);
        if ((sr1 & I2C_SR1_AF) != 0u) {
            return ABC_BUS_ENACK;
        }
        if ((sr1 & (I2C_SR1_BERR | I2C_SR1_ARLO)) != 0u) {
            return ABC_BUS_EBUS;
        }
        if ((sr1 & flag) != 0u) {
            return ABC_BUS_OK;
        }
        if ((uint32_t)(board_micros() - start) >= BOARD_I2C_FLAG_TIMEOUT_US) {
            break;
        }
    }
    return ABC_BUS_ETIMEOUT;
}

/* Wait until (reg & mask) == 0; true when it happened within the timeout. */
static bool wait_clear(volatile uint32_t *reg, uint32_t mask)
{
    uint32_t start = board_micros();
    uint32_t polls;

    for (polls = 0u; polls < s_i2c.polls_max; polls++) {
        if ((*reg & mask) == 0u) {
            return true;
        }
        if ((uint32_t)(board_micros() - start) >= BOARD_I2C_FLAG_TIMEOUT_US) {
            break;
        }
    }
    return false;
}

static void cr1_set(uint32_t bits)
{
    uint32_t reg = I2C_CR1(I2C_DEV);
    reg |= bits;
    I2C_CR1(I2C_DEV) = reg;
}

static void cr1_clear(uint32_t bits)
{
    uint32_t reg = I2C_CR1(I2C_DEV);
    reg &= ~bits;
    I2C_CR1(I2C_DEV) = reg;
}

/* Reading SR1 then SR2 clears ADDR. */
static void clear_addr(void)
{
    (void)I2C_SR1(I2C_DEV);
    (void)I2C_SR2(I2C_DEV);
}

/* Wait for a free bus (recovering once if BUSY stays set), set ACK and POS as the transfer needs
 * (ack_pos: I2C_CR1_ACK and/or I2C_CR1_POS, the others cleared), send START and the address byte,
 * wait for ADDR. ADDR is left set for the caller. ACK/POS are set here, after the recovery: its
 * SWRST leaves CR1 = PE, and a read started with ACK = 0 NACKs its first byte while the peripheral
 * goes on clocking until STOP (RM0090 27.3.3), so the next bytes would read 0xFF (issue 24). */
static int begin(uint8_t addr_byte, uint32_t ack_pos)
{
    int rc;

    if (!wait_clear(&I2C_SR2(I2C_DEV), I2C_SR2_BUSY)) {
        g_board_diag.i2c_recoveries++;
        bus_recover();
        if (!wait_clear(&I2C_SR2(I2C_DEV), I2C_SR2_BUSY)) {
            return ABC_BUS_EBUS;
        }
    }
    cr1_clear(~ack_pos & (I2C_CR1_ACK | I2C_CR1_POS));
    cr1_set(ack_pos);
    cr1_set(I2C_CR1_START);
    rc = wait_sr1(I2C_SR1_SB);
    if (rc != ABC_BUS_OK) {
        return rc;
    }
    I2C_DR(I2C_DEV) = addr_byte;                  /* SR1 read + DR write clears SB */
    return wait_sr1(I2C_SR1_ADDR);
}

/* Send STOP and wait until the hardware has put it on the bus. */
static bool stop_and_wait(void)
{
    cr1_set(I2C_CR1_STOP);
    return wait_clear(&I2C_CR1(I2C_DEV), I2C_CR1_STOP);
}

/* End a failed transfer, count it, leave the bus usable; returns rc. */
static int fail(int rc)
{
    /* A STOP already asked for must be on the bus before CR1 is written (RM0090 27.6.1). */
    (void)wait_clear(&I2C_CR1(I2C_DEV), I2C_CR1_STOP);
    cr1_clear(I2C_CR1_ACK | I2C_CR1_POS);
    if (rc == ABC_BUS_ENACK) {
        g_board_diag.i2c_nack++;
        I2C_SR1(I2C_DEV) = ~I2C_SR1_AF;           /* rc_w0: clears AF only */
        if (!stop_and_wait()) {
            g_board_diag.i2c_recoveries++;
            bus_recover();
        }
        return rc;
    }
    if (rc == ABC_BUS_ETIMEOUT) {
        g_board_diag.i2c_timeout++;
    } else {
        g_board_diag.i2c_bus_error++;
    }
    /* Timeout or bus error: the state of the bus is unknown; free it and start over. */
    g_board_diag.i2c_recoveries++;
    bus_recover();
    return rc;
}

/* ---- Transfers ------------------------------------------------------------------------------- */

int board_i2c_write(void *ctx, uint8_t addr7, const uint8_t *buf, size_t n)
{
    size_t i;
    int rc;

    if (ctx != (void *)&s_i2c || !s_i2c.configured || buf == NULL || n == 0u || addr7 > 0x7Fu) {
        return ABC_BUS_EBUS;
    }
    rc = begin((uint8_t)(addr7 << 1), 0u);
    if (rc != ABC_BUS_OK) {
        return fail(rc);
    }
    clear_addr();
    for (i = 0u; i < n; i++) {
        rc = wait_sr1(I2C_SR1_TXE);
        if (rc != ABC_BUS_OK) {
            return fail(rc);
        }
        I2C_DR(I2C_DEV) = buf[i];
    }
    rc = wait_sr1(I2C_SR1_BTF);                   /* last byte shifted out and acknowledged */
    if (rc != ABC_BUS_OK) {
        return fail(rc);
    }
    if (!stop_and_wait()) {
        return fail(ABC_BUS_ETIMEOUT);
    }
    return ABC_BUS_OK;
}

int board_i2c_read(void *ctx, uint8_t addr7, uint8_t *buf, size_t n)
{
    uint32_t primask;
    size_t i = 0u;
    int rc;

    if (ctx != (void *)&s_i2c || !s_i2c.configured || buf == NULL || n == 0u || addr7 > 0x7Fu) {
        return ABC_BUS_EBUS;
    }

    /* 1 byte: ACK = POS = 0; 2 bytes: ACK and POS (the NACK goes to the byte after the next); more: ACK */
    rc = begin((uint8_t)((addr7 << 1) | 1u),
               n == 1u ? 0u : n == 2u ? (I2C_CR1_ACK | I2C_CR1_POS) : I2C_CR1_ACK);
    if (rc != ABC_BUS_OK) {
        return fail(rc);
    }

    if (n == 1u) {
        /* ACK already 0; clear ADDR and program STOP back to back. */
        primask = cpu_irq_save();
        clear_addr();
        cr1_set(I2C_CR1_STOP);
        cpu_irq_restore(primask);
        rc = wait_sr1(I2C_SR1_RXNE);
        if (rc != ABC_BUS_OK) {
            return fail(rc);
        }
        buf[0] = (uint8_t)I2C_DR(I2C_DEV);
    } else if (n == 2u) {
        primask = cpu_irq_save();
        clear_addr();
        cr1_clear(I2C_CR1_ACK);
        cpu_irq_restore(primask);
        rc = wait_sr1(I2C_SR1_BTF);              /* byte 1 in DR, byte 2 in the shift register */
        if (rc != ABC_BUS_OK) {
            return fail(rc);
        }
        primask = cpu_irq_save();
        cr1_set(I2C_CR1_STOP);
        buf[0] = (uint8_t)I2C_DR(I2C_DEV);
        cpu_irq_restore(primask);
        buf[1] = (uint8_t)I2C_DR(I2C_DEV);
        /* POS is cleared below, once STOP is off the bus: no CR1 write while STOP is pending
         * (RM0090 27.6.1: it could set a second STOP). */
    } else {
        clear_addr();
        while (n - i > 3u) {
            rc = wait_sr1(I2C_SR1_RXNE);
            if (rc != ABC_BUS_OK) {
                return fail(rc);
            }
            buf[i++] = (uint8_t)I2C_DR(I2C_DEV);
        }
        rc = wait_sr1(I2C_SR1_BTF);              /* N-2 in DR, N-1 in the shift register */
        if (rc != ABC_BUS_OK) {
            return fail(rc);
        }
        cr1_clear(I2C_CR1_ACK);                  /* byte N will be NACKed */
        buf[i++] = (uint8_t)I2C_DR(I2C_DEV);     /* N-2 */
        rc = wait_sr1(I2C_SR1_BTF);              /* N-1 in DR, N in the shift register */
        if (rc != ABC_BUS_OK) {
            return fail(rc);
        }
        primask = cpu_irq_save();
        cr1_set(I2C_CR1_STOP);
        buf[i++] = (uint8_t)I2C_DR(I2C_DEV);     /* N-1 */
        cpu_irq_restore(primask);
        rc = wait_sr1(I2C_SR1_RXNE);
        if (rc != ABC_BUS_OK) {
            return fail(rc);
        }
        buf[i] = (uint8_t)I2C_DR(I2C_DEV);       /* N */
    }

    if (!wait_clear(&I2C_CR1(I2C_DEV), I2C_CR1_STOP)) {
        return fail(ABC_BUS_ETIMEOUT);
    }
    if (n == 2u) {
        cr1_clear(I2C_CR1_POS);
    }
    return ABC_BUS_OK;
}
