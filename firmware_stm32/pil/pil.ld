/*
 * pil.ld - memory and sections of the processor-in-the-loop image (firmware_stm32/pil).
 *
 * The STM32F429's memory (as ld/stm32f429_memory.ld) with a two-word vector table instead
 * of the firmware's 107 entries (sections.ld asserts those, so it is not reused):
 * flash 1 MB at 0x08000000: vector table, pil_api/pil_layout, code, read-only data,
 * .data load image; SRAM 192 KB at 0x20000000, from the bottom: the stack (descending
 * from _estack, so an overflow leaves SRAM and faults in the emulator), .data, .bss.
 * No heap (no `end` symbol). The stack size defaults to 8 KB (--defsym=__stack_size__=N).
 */
ENTRY(pil_reset)

MEMORY
{
    rom (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    ram (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
}

__stack_size__ = DEFINED(__stack_size__) ? __stack_size__ : 8K;

SECTIONS
{
    .isr_vector : {
        KEEP(*(.isr_vector))
    } >rom

    .pil_api : {
        . = ALIGN(4);
        KEEP(*(.pil_api))
    } >rom

    .text : {
        . = ALIGN(4);
        *(.text .text.*)
        *(.glue_7) *(.glue_7t) *(.vfp11_veneer) *(.v4_bx)
        . = ALIGN(4);
    } >rom

    .rodata : {
        . = ALIGN(4);
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } >rom

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } >rom
    .ARM.exidx : {
        __exidx_start = .;
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
        __exidx_end = .;
    } >rom

    . = ALIGN(4);
    _etext = .;

    .stack (NOLOAD) : {
        . = ALIGN(8);
        __stack_start__ = .;
        . = . + __stack_size__;
        . = ALIGN(8);
        _estack = .;
    } >ram

    .data : {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } >ram AT>rom
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) : {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } >ram

    .ARM.attributes 0 : { *(.ARM.attributes) }
}

ASSERT(ADDR(.isr_vector) == ORIGIN(rom), "the vector table must start flash")
ASSERT((_estack & 7) == 0, "the initial stack pointer must be 8-byte aligned")
