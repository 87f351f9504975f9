/*
 * stm32f429_memory.ld - memory of the STM32F429IGT6 (RM0090 section 2.3, DS9405 table 10),
 * then the generic sections (sections.ld, found through -L on the linker's search path).
 *
 *   rom     the image: the first 512 KB (0x08000000-0x0807FFFF), bank 1 on every flash map (a 1 MB
 *           part with DB1M = 1 has its bank 2 from 0x08080000; board.h)
 *   param   0x080C0000-0x080FFFFF, 256 KB: the parameter log on the 1 MB parts (sectors 10 and 11, or
 *           18 and 19 of bank 2 with DB1M; app/param_store.c, board/flash.c; on a 2 MB part the log is
 *           at 0x081C0000); nothing of the image goes there
 *   ram     192 KB SRAM, contiguous: SRAM1 112 KB 0x20000000-0x2001BFFF,
 *           SRAM2 16 KB 0x2001C000-0x2001FFFF, SRAM3 64 KB 0x20020000-0x2002FFFF
 *   ccmram  64 KB core-coupled data RAM, CPU only (no DMA, no instruction fetch)
 */
MEMORY
{
    rom    (rx)  : ORIGIN = 0x08000000, LENGTH = 512K
    param  (r)   : ORIGIN = 0x080C0000, LENGTH = 256K
    ram    (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
    ccmram (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

INCLUDE sections.ld
