/*
 * stm32f429_memory.ld - memory of the STM32F429IGT6 (RM0090 section 2.3, DS9405 table 10),
 * then the generic sections (sections.ld, found through -L on the linker's search path).
 *
 *   rom     the image: sectors 0-9 of the 1 MB flash (0x08000000-0x080BFFFF, 768 KB)
 *   param   sectors 10 and 11 (128 KB each, 0x080C0000-0x080FFFFF): the parameter log
 *           (app/param_store.c, board/flash.c); nothing of the image goes there
 *   ram     192 KB SRAM, contiguous: SRAM1 112 KB 0x20000000-0x2001BFFF,
 *           SRAM2 16 KB 0x2001C000-0x2001FFFF, SRAM3 64 KB 0x20020000-0x2002FFFF
 *   ccmram  64 KB core-coupled data RAM, CPU only (no DMA, no instruction fetch)
 */
MEMORY
{
    rom    (rx)  : ORIGIN = 0x08000000, LENGTH = 768K
    param  (r)   : ORIGIN = 0x080C0000, LENGTH = 256K
    ram    (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
    ccmram (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

INCLUDE sections.ld
