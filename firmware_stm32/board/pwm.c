/*
 * pwm.c - ESC pulse on one channel of a general-purpose timer (TIM3 CH1 on PA6 by default).
 *
 * The timer counts at 1 MHz (PSC = f_TIM / 1 MHz - 1 = 89 at 90 MHz) over a frame of
 * BOARD_PWM_FRAME_HZ (ARR = 1e6 / f - 1: 19999 at 50 Hz, 2499 at 400 Hz), in PWM mode 1
 * (OCxM = 110: output high while CNT < CCRx), so CCRx is the pulse width in microseconds.
 * CCRx and ARR are preloaded (OCxPE, ARPE): a new width starts with the next frame, never
 * mid-pulse. The width is always clamped to [BOARD_PWM_MIN_US, BOARD_PWM_MAX_US].
 */
#include "board.h"
#include "board_periph.h"

#if BOARD_PWM_CHANNEL <= 2
#define PWM_CCMR TIM_CCMR1(PWM_TIM)
#else
#define PWM_CCMR TIM_CCMR2(PWM_TIM)
#endif
#define PWM_CCR  TIM_CCR(PWM_TIM, BOARD_PWM_CHANNEL)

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

    /* The pin last, once the timer already makes neutral pulses. */
    board_gpio_setup(BOARD_PWM_PORT, BOARD_PWM_PIN, GPIO_MODE_AF, GPIO_OTYPE_PP, GPIO_OSPEED_LOW,
                     GPIO_PUPD_NONE, BOARD_PWM_AF);

    g_board_diag.pwm_us = (uint16_t)BOARD_PWM_NEUTRAL_US;
    return 0;
}

uint16_t board_pwm_write_us(uint16_t us)
{
    uint16_t out = board_calc_pwm_clamp_us(us, (uint16_t)BOARD_PWM_MIN_US, (uint16_t)BOARD_PWM_MAX_US);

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
