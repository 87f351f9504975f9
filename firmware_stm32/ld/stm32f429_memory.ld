/*
 * stm32f429_memory.ld - memory of the STM32F429IGT6 (RM0090 section 2.3, DS9405 table 10),
 * then the generic sections (sections.ld, found through -L on the linker's search path).
 *
 *   rom     1 MB flash (bank 1 and bank 2 of the 1 MB part; 0x08000000-0x080FFFFF)
 *   ram     192 KB SRAM, contiguous: SRAM1 112 KB 0x20000000-0x2001BFFF,
 *           SRAM2 16 KB 0x2001C000-0x2001FFFF, SRAM3 64 KB 0x20020000-0x2002FFFF
 *   ccmram  64 KB core-coupled data RAM, CPU only (no DMA, no instruction fetch)
 */
MEMORY
{
    rom    (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    ram    (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
    ccmram (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

INCLUDE sections.ld
