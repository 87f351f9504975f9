/*
 * flash.c - erase and program of the parameter sectors of the embedded flash (RM0090 section 3.5-3.9).
 *
 * Sequence (RM0090 3.5.3 sector erase, 3.5.4 programming, 3.7.2 unlocking): wait until FLASH_SR.BSY
 * is clear; unlock FLASH_CR with KEY1 then KEY2 in FLASH_KEYR when LOCK is set; clear the error
 * flags of an earlier operation (write 1); x32 parallelism (PSIZE = 10, for 2.7-3.6 V); erase: SER
 * with SNB, then STRT; program: PG, then one 32-bit write per word at its address; wait BSY after
 * each; check OPERR/WRPERR/PGAERR/PGPERR/PGSERR; clear PG/SER and set LOCK again. The CPU stalls on
 * every fetch from the bank an operation runs in: with the log in the code's bank (the 1 MB part with
 * DB1M = 0) a word program takes microseconds, a 128 KB sector erase up to seconds, so the erase
 * lengthens the watchdog first and restores it after (iwdg.c); the PWM timer keeps its output
 * meanwhile, received UART bytes may be lost to overrun (the ground station retries). The sectors come
 * from the part's flash map (board_flash_map_init, board.h), in bank 2 where there is one.
 */
#include "board.h"
#include "board_periph.h"

#define FLASH_WAIT_POLLS 0x40000000u  /* bounded; BSY ends long before */

static int wait_idle(void)
{
    uint32_t polls;
    for (polls = 0u; polls < FLASH_WAIT_POLLS; ++polls) {
        if ((FLASH_SR & FLASH_SR_BSY) == 0u) {
            return (FLASH_SR & FLASH_SR_ERRORS) != 0u ? -1 : 0;
        }
    }
    return -1;
}

static bool bor_level3(void)
{
    return (FLASH_OPTCR & FLASH_OPTCR_BOR_LEV_MASK) == FLASH_OPTCR_BOR_LEV3;
}

static int unlock(void)
{
    if (!bor_level3()) {
        return -1;                               /* below 2.7 V x32 programming is out of spec: no writes */
    }
    if (wait_idle() != 0 && (FLASH_SR & FLASH_SR_BSY) != 0u) {
        return -1;
    }
    FLASH_SR = FLASH_SR_ERRORS | FLASH_SR_EOP;     /* rc_w1: clear what an earlier operation left */
    if ((FLASH_CR & FLASH_CR_LOCK) != 0u) {
        FLASH_KEYR = FLASH_KEY1;
        FLASH_KEYR = FLASH_KEY2;
    }
    if ((FLASH_CR & FLASH_CR_LOCK) != 0u) {
        return -1;
    }
    FLASH_CR = (FLASH_CR & ~(FLASH_CR_PSIZE_MASK | FLASH_CR_SNB_MASK | FLASH_CR_PG | FLASH_CR_SER)) | FLASH_CR_PSIZE_X32;
    return 0;
}

static void lock(void)
{
    FLASH_CR = (FLASH_CR & ~(FLASH_CR_PG | FLASH_CR_SER | FLASH_CR_SNB_MASK)) | FLASH_CR_LOCK;
}

/* After an erase the ART caches may hold lines of the erased sector (RM0090 3.5.2: "the instruction and
 * data caches should be flushed"; ST's HAL resets them after every erase): both caches off, ICRST and
 * DCRST set and cleared (only allowed with the cache off, RM0090 3.9.1), then on again as they were. */
static void cache_reset(void)
{
    uint32_t acr = FLASH_ACR & ~(FLASH_ACR_ICRST | FLASH_ACR_DCRST);
    uint32_t off = acr & ~(FLASH_ACR_ICEN | FLASH_ACR_DCEN);
    FLASH_ACR = off;
    FLASH_ACR = off | FLASH_ACR_ICRST | FLASH_ACR_DCRST;
    FLASH_ACR = off;
    FLASH_ACR = acr;
}

static board_flash_map_t s_map;      /* base 0: unknown */

int board_flash_map_init(void)
{
    static const board_flash_map_t maps[3] = {
        {0x080C0000u, {10u, 11u}, 0u},    /* 1 MB, one bank: sectors 10, 11 */
        {0x080C0000u, {22u, 23u}, 1u},    /* 1 MB, DB1M: bank 2 sectors 18, 19 (SNB = sector + 4) */
        {0x081C0000u, {26u, 27u}, 1u},    /* 2 MB: bank 2 sectors 22, 23 */
    };
    uint32_t kb = FLASH_SIZE_KB;
    uint32_t k = kb == 2048u ? 2u : kb != 1024u ? 3u : (FLASH_OPTCR & FLASH_OPTCR_DB1M) != 0u ? 1u : 0u;
    if (k > 2u) {
        s_map.base = 0u;
        return -1;
    }
    s_map = maps[k];
    return 0;
}

const board_flash_map_t *board_flash_map(void)
{
    return s_map.base != 0u ? &s_map : (const board_flash_map_t *)0;
}

static uint8_t s_erasing;         /* 1: an erase was started; board_flash_poll ends it */
static uint8_t s_stretched;       /* the watchdog was lengthened for it (an erase in the code's bank) */

int board_flash_erase_start(uint32_t s)
{
    uint32_t snb;
    if (s_map.base == 0u || s >= BOARD_PARAM_SECTORS || s_erasing != 0u) {
        return -1;                               /* only the parameter sectors, never the image's */
    }
    snb = s_map.snb[s];
    if (unlock() != 0) {
        lock();
        return -1;
    }
    s_stretched = s_map.own_bank == 0u ? 1u : 0u;
    if (s_stretched != 0u) {
        board_watchdog_stretch();                /* the core stalls on its next fetch until the erase ends */
    }
    FLASH_CR = (FLASH_CR & ~FLASH_CR_SNB_MASK) | FLASH_CR_SER | ((snb << FLASH_CR_SNB_SHIFT) & FLASH_CR_SNB_MASK);
    FLASH_CR |= FLASH_CR_STRT;
    s_erasing = 1u;
    return 0;
}

int board_flash_poll(void)
{
    int r;
    if (s_erasing == 0u) {
        return 0;
    }
    if ((FLASH_SR & FLASH_SR_BSY) != 0u) {
        return 1;
    }
    r = (FLASH_SR & FLASH_SR_ERRORS) != 0u ? -1 : 0;
    lock();
    cache_reset();
    if (s_stretched != 0u) {
        (void)board_watchdog_start();            /* the profile's timeout again */
        s_stretched = 0u;
    }
    s_erasing = 0u;
    return r;
}

int board_flash_program(uint32_t addr, const uint32_t *words, uint32_t n)
{
    uint32_t i;
    int r = 0;
    if (s_erasing != 0u || (addr & 3u) != 0u || s_map.base == 0u || addr < s_map.base ||
        addr + 4u * n > s_map.base + BOARD_PARAM_SECTORS * BOARD_PARAM_SECTOR_BYTES) {
        return -1;
    }
    if (unlock() != 0) {
        lock();
        return -1;
    }
    FLASH_CR |= FLASH_CR_PG;
    for (i = 0u; i < n && r == 0; ++i) {
        *(volatile uint32_t *)(addr + 4u * i) = words[i];
        r = wait_idle();
    }
    lock();
    return r;
}

/* Brown-out reset at level 3 (BOR_LEV = 00: reset below 2.70 V; RM0090 3.7.1, 5.2.2): the factory
 * value 11 (off) lets the part run down to 1.8 V, where x32 programming and 5 wait states at 180 MHz
 * are out of specification. Programmed once, at the first boot that finds it unset (RM0090 3.7.2:
 * OPTKEY1/OPTKEY2 into OPTKEYR, the new value into OPTCR, OPTSTRT, wait BSY); a read-modify-write
 * that keeps RDP, nWRP and the user bits. 0 when already set, 1 when written now, -1 on a failure
 * (then the flash writes above refuse: the parameter log is not written below 2.7 V). */
int board_flash_bor_init(void)
{
    uint32_t reg;
    int r;
    if (bor_level3()) {
        return 0;
    }
    FLASH_SR = FLASH_SR_ERRORS | FLASH_SR_EOP;
    if (wait_idle() != 0) {
        return -1;
    }
    if ((FLASH_OPTCR & FLASH_OPTCR_OPTLOCK) != 0u) {
        FLASH_OPTKEYR = FLASH_OPTKEY1;
        FLASH_OPTKEYR = FLASH_OPTKEY2;
    }
    if ((FLASH_OPTCR & FLASH_OPTCR_OPTLOCK) != 0u) {
        return -1;
    }
    if (board_watchdog_hw_option()) {
        board_watchdog_stretch();                /* the core stalls while the option bytes are written */
    }
    reg = FLASH_OPTCR & ~(FLASH_OPTCR_BOR_LEV_MASK | FLASH_OPTCR_OPTSTRT | FLASH_OPTCR_OPTLOCK);
    FLASH_OPTCR = reg | FLASH_OPTCR_BOR_LEV3;
    FLASH_OPTCR = reg | FLASH_OPTCR_BOR_LEV3 | FLASH_OPTCR_OPTSTRT;
    r = wait_idle();
    FLASH_OPTCR |= FLASH_OPTCR_OPTLOCK;
    return (r == 0 && bor_level3()) ? 1 : -1;
}
