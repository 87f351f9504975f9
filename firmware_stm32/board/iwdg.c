/*
 * iwdg.c - independent watchdog, clocked by the LSI (about 32 kHz, 17..47 kHz over parts and
 * temperature), so it also resets the chip when the main clock has failed.
 *
 * Timeout = 4 * 2^PR * (RLR + 1) / f_LSI (RM0090 section 21.3). BOARD_IWDG_TIMEOUT_MS 500 gives
 * PR 0, RLR 3999: 500 ms nominal, 340..940 ms over the LSI range. Sequence: KR = 0xCCCC (start,
 * turns the LSI on), KR = 0x5555 (unlock PR/RLR), PR, RLR, wait until SR.PVU/RVU clear (the
 * values cross into the LSI domain; bounded), KR = 0xAAAA (reload).
 */
#include "board.h"
#include "board_periph.h"

/* SR.PVU/RVU clear within 5 LSI periods at the slowest LSI (about 300 us); the bound is far
 * above that but still finite. */
#define IWDG_UPDATE_WAIT_US 10000u

int board_watchdog_start(void)
{
    uint32_t pr;
    uint32_t rlr;
    uint32_t start;
    uint32_t polls;
    uint32_t reg;

    if (board_calc_iwdg(BOARD_IWDG_TIMEOUT_MS, BOARD_LSI_HZ, &pr, &rlr) != 0) {
        return -1;
    }
#if BOARD_IWDG_FREEZE_IN_DEBUG
    /* Counter stopped while a debugger holds the core halted (no effect without a debugger). */
    reg = DBGMCU_APB1_FZ;
    reg |= DBGMCU_APB1_FZ_DBG_IWDG_STOP;
    DBGMCU_APB1_FZ = reg;
#else
    (void)reg;
#endif

    IWDG_KR = IWDG_KR_START;
    IWDG_KR = IWDG_KR_UNLOCK;
    IWDG_PR = pr & IWDG_PR_MASK;
    IWDG_RLR = rlr & IWDG_RLR_MASK;

    start = board_micros();
    for (polls = 0u; polls < 0x01000000u; polls++) {
        if ((IWDG_SR & (IWDG_SR_PVU | IWDG_SR_RVU)) == 0u) {
            IWDG_KR = IWDG_KR_RELOAD;
            return 0;
        }
        if ((uint32_t)(board_micros() - start) >= IWDG_UPDATE_WAIT_US) {
            break;
        }
    }
    IWDG_KR = IWDG_KR_RELOAD;   /* running, maybe with the previous values (reset: PR 0, RLR 0xFFF, 512 ms) */
    return -1;
}

bool board_watchdog_hw_option(void)
{
    return (FLASH_OPTCR & FLASH_OPTCR_WDG_SW) == 0u;
}

void board_watchdog_refresh(void)
{
    IWDG_KR = IWDG_KR_RELOAD;
}

void board_watchdog_stretch(void)
{
    uint32_t start = board_micros();
    IWDG_KR = IWDG_KR_RELOAD;
    IWDG_KR = IWDG_KR_UNLOCK;
    IWDG_PR = 6u;                 /* /256: 4 * 64 * 4096 / 32 kHz = 32.8 s nominal */
    IWDG_RLR = IWDG_RLR_MASK;
    while ((IWDG_SR & (IWDG_SR_PVU | IWDG_SR_RVU)) != 0u && (uint32_t)(board_micros() - start) < IWDG_UPDATE_WAIT_US) {
    }
    IWDG_KR = IWDG_KR_RELOAD;
}
