/*
 * pwm.c - ESC pulse on one channel of a general-purpose timer (TIM3 CH1 on PA6 by default).
 *
 * The timer counts at 1 MHz (PSC = f_TIM / 1 MHz - 1 = 89 at 90 MHz) over a frame of
 * BOARD_PWM_FRAME_HZ (ARR = 1e6 / f - 1: 19999 at 50 Hz, 2499 at 400 Hz), in PWM mode 1
 * (OCxM = 110: output high while CNT < CCRx), so CCRx is the pulse width in microseconds.
 * CCRx and ARR are preloaded (OCxPE, ARPE): a new width starts with the next frame, never
 * mid-pulse. The width is always clamped to [BOARD_PWM_MIN_US, BOARD_PWM_MAX_US].
 *
 * Neutral-safe state without a clock: the pin as a GPIO output driven low (board_pwm_hold_low),
 * no pulses, so the ESC sees signal loss and stops. The pin is in it from the first instructions
 * after reset (startup.c) until board_pwm_init hands it to the timer, and for good on HSI:
 * 1500 timer counts on the HSI are 1500 us only within its tolerance (+-1 % at 25 C: 1485..1515
 * us; -8..+4.5 % over temperature), while the profile's dead zone ends 7 us above neutral. So on
 * HSI the board does not control: the timer is set up but the pin stays low, every write is
 * counted (pwm_held) and answered with neutral, and board_init reports BOARD_INIT_ERR_CLOCK
 * (ABC_HAL_FLAG_CLOCK_FALLBACK and ABC_HAL_FLAG_INIT_ERROR; the app marks APP_FAULT_HAL).
 * DBGMCU_APB1_FZ.DBG_TIMx_STOP freezes the counter while a debugger halts the core, so a
 * halted core does not keep the last pulse running: the line holds its level and no edges come
 * (signal loss for the ESC). A halt inside a pulse holds the line high: with the ESC powered, debug
 * through firmware_stm32/debug/esc_halt.cfg (OpenOCD lets that pulse end, then sends none; docs/board.md).
 */
#include "board.h"
#include "board_periph.h"

#if BOARD_PWM_CHANNEL <= 2
#define PWM_CCMR TIM_CCMR1(PWM_TIM)
#else
#define PWM_CCMR TIM_CCMR2(PWM_TIM)
#endif
#define PWM_CCR  TIM_CCR(PWM_TIM, BOARD_PWM_CHANNEL)

static bool s_pwm_hold;   /* on HSI: the pin stays low and writes are not output */

/* Register writes only (no RAM): usable before .data/.bss exist and from fault handlers. */
void board_pwm_hold_low(void)
{
    uint32_t base = GPIO_BASE(BOARD_PWM_PORT);
    uint32_t reg;

    reg = RCC_AHB1ENR;
    reg |= RCC_AHB1ENR_GPIOEN(BOARD_PWM_PORT);
    RCC_AHB1ENR = reg;
    (void)RCC_AHB1ENR;                            /* the port's clock is on before its registers */
    GPIO_BSRR(base) = GPIO_BSRR_BR(BOARD_PWM_PIN);  /* ODR low before the pin becomes an output */
    reg = GPIO_PUPDR(base);
    reg &= ~GPIO_MODE_MASK(BOARD_PWM_PIN);
    reg |= GPIO_MODE(BOARD_PWM_PIN, GPIO_PUPD_PULLDOWN);
    GPIO_PUPDR(base) = reg;
    reg = GPIO_OTYPER(base);
    reg &= ~(1u << BOARD_PWM_PIN);                /* push-pull */
    GPIO_OTYPER(base) = reg;
    reg = GPIO_MODER(base);
    reg &= ~GPIO_MODE_MASK(BOARD_PWM_PIN);
    reg |= GPIO_MODE(BOARD_PWM_PIN, GPIO_MODE_OUTPUT);
    GPIO_MODER(base) = reg;
}

int board_pwm_init(void)
{
    const board_clocks_t *clk = board_clocks();
    uint32_t psc = board_calc_tim_psc(clk->tim_apb1_hz, BOARD_PWM_TICK_HZ);
    uint32_t arr = board_calc_tim_arr(BOARD_PWM_TICK_HZ, BOARD_PWM_FRAME_HZ);
    uint32_t reg;

    if (psc == BOARD_CALC_INVALID || arr == BOARD_CALC_INVALID) {
        return -1;   /* the pin stays an input: the ESC sees no pulses */
    }

    board_rcc_enable(&RCC_APB1ENR, PWM_TIM_RCC_EN);

    /* A debugger halting the core stops the counter (RM0090 38.16.4), not only the watchdog. */
    reg = DBGMCU_APB1_FZ;
    reg |= DBGMCU_APB1_FZ_DBG_TIM(BOARD_PWM_TIMER);
    DBGMCU_APB1_FZ = reg;

    TIM_CR1(PWM_TIM) = 0u;                       /* stopped, up-counting, edge-aligned */
    TIM_PSC(PWM_TIM) = psc;
    TIM_ARR(PWM_TIM) = arr;
    PWM_CCR = BOARD_PWM_NEUTRAL_US;

    reg = PWM_CCMR;
    reg &= ~(TIM_CCMR_CCS_MASK(BOARD_PWM_CHANNEL) | TIM_CCMR_OCM_MASK(BOARD_PWM_CHANNEL) |
             TIM_CCMR_OCFE(BOARD_PWM_CHANNEL) | TIM_CCMR_OCCE(BOARD_PWM_CHANNEL));
    reg |= TIM_CCMR_OCM(BOARD_PWM_CHANNEL, TIM_CCMR_OCM_PWM1) | TIM_CCMR_OCPE(BOARD_PWM_CHANNEL);
    PWM_CCMR = reg;

    reg = TIM_CCER(PWM_TIM);
    reg &= ~(TIM_CCER_CCP(BOARD_PWM_CHANNEL) | TIM_CCER_CCNP(BOARD_PWM_CHANNEL));  /* active high */
    reg |= TIM_CCER_CCE(BOARD_PWM_CHANNEL);
    TIM_CCER(PWM_TIM) = reg;

    TIM_CR1(PWM_TIM) = TIM_CR1_ARPE;
    TIM_EGR(PWM_TIM) = TIM_EGR_UG;               /* load PSC, ARR and CCR from preload */
    TIM_SR(PWM_TIM) = 0u;
    TIM_CR1(PWM_TIM) = TIM_CR1_ARPE | TIM_CR1_CEN;

    s_pwm_hold = !board_clock_on_hse();
    if (s_pwm_hold) {
        board_pwm_hold_low();                    /* on HSI: no pulses (see the file comment) */
        g_board_diag.pwm_us = 0u;
        return 0;
    }

    /* The pin last, once the timer already makes neutral pulses. */
    board_gpio_setup(BOARD_PWM_PORT, BOARD_PWM_PIN, GPIO_MODE_AF, GPIO_OTYPE_PP, GPIO_OSPEED_LOW,
                     GPIO_PUPD_NONE, BOARD_PWM_AF);

    g_board_diag.pwm_us = (uint16_t)BOARD_PWM_NEUTRAL_US;
    return 0;
}

uint16_t board_pwm_write_us(uint16_t us)
{
    uint16_t out = board_calc_pwm_clamp_us(us, (uint16_t)BOARD_PWM_MIN_US, (uint16_t)BOARD_PWM_MAX_US);

    if (s_pwm_hold) {
        if (us != (uint16_t)BOARD_PWM_NEUTRAL_US) {
            g_board_diag.pwm_held++;
        }
        return (uint16_t)BOARD_PWM_NEUTRAL_US;   /* nothing is output: the ESC is stopped */
    }
    if (out != us) {
        g_board_diag.pwm_clamped++;
    }
    PWM_CCR = out;
    g_board_diag.pwm_us = out;
    return out;
}

void board_pwm_failsafe(void)
{
    PWM_CCR = BOARD_PWM_NEUTRAL_US;
}

/* Before a reset: let the pulse in progress end, then the pin as a GPIO driven low (board_pwm_hold_low), so
 * that the reset never cuts a pulse short: a 1500 us pulse cut at 1200 us is a valid reverse command for
 * a bidirectional ESC, outside the clamp (issue 24). Any pulse has ended once CNT >= BOARD_PWM_MAX_US (the
 * clamp: no CCR is larger); close to the end of the frame it waits for the next pulse to end instead, so
 * the pin is taken between two pulses. The wait is at most PWM_QUIET_GUARD + BOARD_PWM_MAX_US ticks
 * (1.55 ms at the 1 MHz tick), bounded by a poll count as well; no wait when the pin is not the timer's
 * (before board_pwm_init, on HSI) or the counter is stopped. Register accesses only: fault handlers. */
#define PWM_QUIET_GUARD_TICKS 20u        /* the pin is switched at least this long before the next pulse */
#define PWM_QUIET_POLLS_MAX 400000u      /* > 1.6 ms at 180 MHz with a poll of 2 cycles */

void board_pwm_quiet(void)
{
    uint32_t base = GPIO_BASE(BOARD_PWM_PORT);
    uint32_t polls, cnt, arr;

    if (((GPIO_MODER(base) >> (2u * BOARD_PWM_PIN)) & 3u) == GPIO_MODE_AF &&
        (TIM_CR1(PWM_TIM) & TIM_CR1_CEN) != 0u) {
        arr = TIM_ARR(PWM_TIM);
        for (polls = 0u; polls < PWM_QUIET_POLLS_MAX; ++polls) {
            cnt = TIM_CNT(PWM_TIM);
            if (cnt >= BOARD_PWM_MAX_US && cnt + PWM_QUIET_GUARD_TICKS <= arr) {
                break;
            }
        }
    }
    board_pwm_hold_low();
}
