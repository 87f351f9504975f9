/*
 * clock.c - SYSCLK 180 MHz from the HSE crystal through the main PLL, or HSI 16 MHz as fallback.
 *
 * Sequence of RM0090 section 5.1.4 ("Entering Over-drive mode") with the clock steps of
 * section 6.3: HSE on, PWR clock on, voltage scale 1 (written while the PLL is off, as the
 * F42x requires), PLL configured and started, ODEN then ODSWEN with their ready flags, PLL
 * lock, flash wait states (read back), AHB/APB dividers, switch to the PLL.
 * Every wait is a poll loop bounded by BOARD_CLOCK_WAIT_LOOPS (no timer runs yet); on a
 * timeout the board goes back to HSI with all dividers 1 and the step is reported.
 *
 * Hardware watchdog (option byte WDG_SW = 0): the IWDG runs from reset at its reset values
 * (PR 0, RLR 0xFFF: 512 ms at 32 kHz, 348 ms at 47 kHz), and a missing crystal costs the full
 * HSERDY wait (about 0.5 s on HSI): the waits reload the watchdog every 1024 polls, then.
 *
 * Clock security system (RM0090 6.2.7): CSSON is set once the HSE is ready. If the crystal
 * stops later, the hardware switches SYSCLK to HSI, turns the HSE and the PLL off, sets CSSF
 * and raises the NMI; NMI_Handler holds the ESC line low at once (the timers now count from a
 * clock 11 times slower) and resets the chip, which comes up on HSI with the ESC held.
 */
#include "board.h"
#include "board_periph.h"

static board_clocks_t s_clocks = {
    BOARD_HSI_HZ, BOARD_HSI_HZ, BOARD_HSI_HZ, BOARD_HSI_HZ, BOARD_HSI_HZ, BOARD_HSI_HZ
};
static bool s_on_hse;
static bool s_hw_watchdog;

bool board_clock_on_hse(void)
{
    return s_on_hse;
}

const board_clocks_t *board_clocks(void)
{
    return &s_clocks;
}

/* Poll until (reg & mask) == want, at most BOARD_CLOCK_WAIT_LOOPS times (rounded up to 1024);
 * true when reached. Between blocks of 1024 polls the watchdog is reloaded if it runs from reset. */
static bool wait_bits(volatile uint32_t *reg, uint32_t mask, uint32_t want)
{
    uint32_t i;
    uint32_t j;

    for (i = 0u; i < BOARD_CLOCK_WAIT_LOOPS; i += 1024u) {
        for (j = 0u; j < 1024u; j++) {
            if ((*reg & mask) == want) {
                return true;
            }
        }
        if (s_hw_watchdog) {
            IWDG_KR = IWDG_KR_RELOAD;             /* the IWDG runs from reset (hardware option) */
        }
    }
    return false;
}

/* The crystal's frequency against HSI, before the PLL multiplies it (a 25 MHz crystal on the 8 MHz
 * setting would run the PLL at 3 times its limits). TIM11 CH1 captures HSE_RTC = HSE / RTCPRE
 * (TIM11_OR TI1_RMP = 10, RM0090 19.6 (TIM11_OR); 00, 01 and 11 connect the GPIO pin instead, so 11
 * would capture nothing and fall back to HSI on every boot; RTCPRE 31 keeps HSE_RTC below 1 MHz for any
 * crystal up to 31 MHz, RM0090 6.3.3) every 8 edges, its counter on the HSI-driven APB2 (all dividers 1 here): two successive
 * captures are HSI * 31 * 8 / HSE ticks apart (496 at 8 MHz). Accepted within 1/8 of that: HSI is
 * factory-trimmed to 1 % at 25 C and drifts by a few percent over temperature (DS9405, HSI table). */
#define HSE_CHECK_RTCPRE 31u
#define HSE_CHECK_EDGES (HSE_CHECK_RTCPRE * 8u)
#define HSE_CHECK_TICKS ((uint32_t)(((uint64_t)BOARD_HSI_HZ * HSE_CHECK_EDGES + BOARD_HSE_HZ / 2u) / BOARD_HSE_HZ))

static bool hse_matches_hsi(void)
{
    uint32_t reg;
    uint32_t c[2] = {0u, 0u};
    uint32_t k;
    uint32_t ticks;
    bool got = true;

    board_rcc_enable(&RCC_APB2ENR, RCC_APB2ENR_TIM11EN);
    reg = RCC_CFGR;
    reg &= ~RCC_CFGR_RTCPRE_MASK;
    reg |= RCC_CFGR_RTCPRE(HSE_CHECK_RTCPRE);
    RCC_CFGR = reg;
    TIM_OR(TIM11_BASE) = TIM11_OR_TI1_RMP_HSE_RTC;
    TIM_PSC(TIM11_BASE) = 0u;
    TIM_ARR(TIM11_BASE) = 0xFFFFu;
    TIM_CCMR1(TIM11_BASE) = TIM_CCMR1_CC1S_TI1 | TIM_CCMR1_IC1PSC_8;
    TIM_CCER(TIM11_BASE) = TIM_CCER_CC1E;
    TIM_CR1(TIM11_BASE) = TIM_CR1_CEN;
    for (k = 0u; k < 2u && got; ++k) {
        got = wait_bits(&TIM_SR(TIM11_BASE), TIM_SR_CC1IF, TIM_SR_CC1IF);
        c[k] = TIM_CCR(TIM11_BASE, 1u);            /* the read clears CC1IF */
    }
    TIM_CR1(TIM11_BASE) = 0u;
    TIM_CCER(TIM11_BASE) = 0u;
    TIM_OR(TIM11_BASE) = 0u;
    reg = RCC_APB2ENR;
    reg &= ~RCC_APB2ENR_TIM11EN;
    RCC_APB2ENR = reg;
    ticks = (c[1] - c[0]) & 0xFFFFu;
    return got && ticks >= HSE_CHECK_TICKS - HSE_CHECK_TICKS / 8u && ticks <= HSE_CHECK_TICKS + HSE_CHECK_TICKS / 8u;
}

/* Back to HSI 16 MHz, dividers 1, PLL/HSE/over-drive off, wait states for 16 MHz. */
static board_clock_status_t fall_back_to_hsi(board_clock_status_t why)
{
    uint32_t reg;

    s_on_hse = false;
    reg = RCC_CR;
    reg |= RCC_CR_HSION;
    RCC_CR = reg;
    (void)wait_bits(&RCC_CR, RCC_CR_HSIRDY, RCC_CR_HSIRDY);

    /* Dividers first would briefly over-clock the APBs if the PLL were running: switch first. */
    reg = RCC_CFGR;
    reg &= ~RCC_CFGR_SW_MASK;
    reg |= RCC_CFGR_SW_HSI;
    RCC_CFGR = reg;
    (void)wait_bits(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_HSI);

    reg = RCC_CFGR;
    reg &= ~(RCC_CFGR_HPRE_MASK | RCC_CFGR_PPRE1_MASK | RCC_CFGR_PPRE2_MASK);
    RCC_CFGR = reg;                                   /* all dividers 1 */

    reg = RCC_CR;
    reg &= ~(RCC_CR_PLLON | RCC_CR_HSEON | RCC_CR_CSSON);
    RCC_CR = reg;

    /* Leave over-drive (RM0090 5.1.4): ODSWEN off, wait ODSWRDY low; ODEN off, wait ODRDY low.
     * With the PWR clock still off (first call after reset) these writes do nothing and the
     * flags read 0. */
    reg = PWR_CR;
    reg &= ~PWR_CR_ODSWEN;
    PWR_CR = reg;
    (void)wait_bits(&PWR_CSR, PWR_CSR_ODSWRDY, 0u);
    reg = PWR_CR;
    reg &= ~PWR_CR_ODEN;
    PWR_CR = reg;
    (void)wait_bits(&PWR_CSR, PWR_CSR_ODRDY, 0u);

    reg = FLASH_ACR;
    reg &= ~FLASH_ACR_LATENCY_MASK;
    reg |= FLASH_ACR_LATENCY(board_calc_flash_ws(BOARD_HSI_HZ));
    FLASH_ACR = reg;

    (void)board_calc_clock_tree(BOARD_HSI_HZ, 1u, 1u, 1u, &s_clocks);
    return why;
}

board_clock_status_t board_clock_init(void)
{
    board_pll_t pll;
    board_clocks_t tree;
    uint32_t ws;
    uint32_t reg;

    s_hw_watchdog = board_watchdog_hw_option();
    if (board_calc_pll(BOARD_HSE_HZ, BOARD_PLL_VCO_IN_HZ, BOARD_SYSCLK_HZ, BOARD_PLLP, BOARD_PLLQ,
                       &pll) != 0 ||
        board_calc_clock_tree(BOARD_SYSCLK_HZ, BOARD_AHB_DIV, BOARD_APB1_DIV, BOARD_APB2_DIV,
                              &tree) != 0) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_CONFIG);
    }
    ws = board_calc_flash_ws(tree.hclk_hz);

    /* Start from HSI with the PLL off (after reset it is; after a debugger reset maybe not). */
    (void)fall_back_to_hsi(BOARD_CLOCK_OK);

    /* 1. HSE on: HSEBYP may change only while the HSE is off (HSEON 0 and HSERDY 0). */
    (void)wait_bits(&RCC_CR, RCC_CR_HSERDY, 0u);
    reg = RCC_CR;
    reg &= ~RCC_CR_HSEBYP;
    reg |= (BOARD_HSE_BYPASS != 0) ? RCC_CR_HSEBYP : 0u;
    RCC_CR = reg;
    reg |= RCC_CR_HSEON;
    RCC_CR = reg;
    if (!wait_bits(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY)) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_HSE);
    }
    if (!hse_matches_hsi()) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_HSE_FREQ);
    }
    reg = RCC_CR;
    reg |= RCC_CR_CSSON;                          /* clock security system on the running HSE */
    RCC_CR = reg;

    /* 2. Regulator voltage scale 1 (VOS may be written only while the PLL is off). */
    board_rcc_enable(&RCC_APB1ENR, RCC_APB1ENR_PWREN);
    reg = PWR_CR;
    reg &= ~PWR_CR_VOS_MASK;
    reg |= PWR_CR_VOS_SCALE1;
    PWR_CR = reg;

    /* 3. PLL from HSE; reserved bits of RCC_PLLCFGR keep their reset value. */
    reg = RCC_PLLCFGR;
    reg &= ~RCC_PLLCFGR_FIELDS_MASK;
    reg |= board_calc_pllcfgr(&pll, 1);
    RCC_PLLCFGR = reg;

    reg = RCC_CR;
    reg |= RCC_CR_PLLON;
    RCC_CR = reg;

    /* 4. Over-drive: ODEN, wait ODRDY; ODSWEN, wait ODSWRDY (needed above 168 MHz). */
    reg = PWR_CR;
    reg |= PWR_CR_ODEN;
    PWR_CR = reg;
    if (!wait_bits(&PWR_CSR, PWR_CSR_ODRDY, PWR_CSR_ODRDY)) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_ODRDY);
    }
    reg = PWR_CR;
    reg |= PWR_CR_ODSWEN;
    PWR_CR = reg;
    if (!wait_bits(&PWR_CSR, PWR_CSR_ODSWRDY, PWR_CSR_ODSWRDY)) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_ODSWRDY);
    }

    /* 5. PLL lock. */
    if (!wait_bits(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY)) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_PLL);
    }

    /* 6. Flash: wait states for HCLK, prefetch and caches on; check that the latency took. */
    reg = FLASH_ACR;
    reg &= ~FLASH_ACR_LATENCY_MASK;
    reg |= FLASH_ACR_LATENCY(ws) | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    FLASH_ACR = reg;
    if ((FLASH_ACR & FLASH_ACR_LATENCY_MASK) != FLASH_ACR_LATENCY(ws)) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_FLASH);
    }

    /* 7. Bus dividers before the switch, so no bus ever runs above its limit. */
    reg = RCC_CFGR;
    reg &= ~(RCC_CFGR_HPRE_MASK | RCC_CFGR_PPRE1_MASK | RCC_CFGR_PPRE2_MASK);
    reg |= RCC_CFGR_HPRE(board_calc_hpre_bits(BOARD_AHB_DIV)) |
           RCC_CFGR_PPRE1(board_calc_ppre_bits(BOARD_APB1_DIV)) |
           RCC_CFGR_PPRE2(board_calc_ppre_bits(BOARD_APB2_DIV));
    RCC_CFGR = reg;

    /* 8. SYSCLK from the PLL. */
    reg = RCC_CFGR;
    reg &= ~RCC_CFGR_SW_MASK;
    reg |= RCC_CFGR_SW_PLL;
    RCC_CFGR = reg;
    if (!wait_bits(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL)) {
        return fall_back_to_hsi(BOARD_CLOCK_FALLBACK_SWITCH);
    }

    s_clocks = tree;
    s_on_hse = true;
    return BOARD_CLOCK_OK;
}

void NMI_Handler(void)
{
    if ((RCC_CIR & RCC_CIR_CSSF) != 0u) {
        RCC_CIR = RCC_CIR_CSSC;                   /* clear CSSF, or the NMI comes back at once */
        board_pwm_hold_low();
        board_fault_reset(BOARD_FAULT_CSS);
    }
    board_pwm_hold_low();
    board_fault_reset(BOARD_FAULT_NMI);
}
