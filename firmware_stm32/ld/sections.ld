/*
 * sections.ld - generic Cortex-M sections for a chip script that defines the memory regions
 * rom, ram and ccmram (see stm32f429_memory.ld).
 *
 * Flash: vector table first (it must sit at the start of flash, the boot address), code,
 * read-only data, unwind tables, init arrays, then the initial values of .data.
 * SRAM, from the bottom: the stack (descending from _estack; an overflow leaves SRAM below
 * 0x20000000 instead of running over .data/.bss), .data, .bss. No heap: malloc and friends
 * find no `end` symbol and fail to link, which is how "no dynamic memory" is enforced.
 *
 * The lowest 256 bytes of the stack section are the stack guard (__stack_guard_start__): an MPU
 * region with no access (startup.c), so an overflow faults there before it leaves SRAM.
 *
 * Symbols for startup.c: _sidata (load address of .data), _sdata/_edata, _sbss/_ebss,
 * _estack (initial stack pointer), __stack_guard_start__, __stack_start__, __stack_size__.
 * The stack size defaults to 2,560 B: the call-graph bound of host/stack_usage.py (1,908 B when set)
 * plus room for the next change; tests/vboard/test_memory.py fails when the bound outgrows it.
 * Change it with -Wl,--defsym=__stack_size__=4096.
 */
ENTRY(Reset_Handler)

__stack_size__ = DEFINED(__stack_size__) ? __stack_size__ : 2560;

SECTIONS
{
    .isr_vector : {
        KEEP(*(.isr_vector))
    } >rom

    .text : {
        . = ALIGN(4);
        *(.text .text.*)
        *(.glue_7) *(.glue_7t) *(.vfp11_veneer) *(.v4_bx)
        . = ALIGN(4);
    } >rom

    .rodata : {
        . = ALIGN(4);
        KEEP(*(.abc_build_settings))   /* the profile's settings record (hal_stm32.c), read back by tests */
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } >rom

    .ARM.extab : {
        *(.ARM.extab* .gnu.linkonce.armextab.*)
    } >rom

    .ARM.exidx : {
        __exidx_start = .;
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
        __exidx_end = .;
    } >rom

    .preinit_array : {
        . = ALIGN(4);
        PROVIDE_HIDDEN(__preinit_array_start = .);
        KEEP(*(.preinit_array))
        PROVIDE_HIDDEN(__preinit_array_end = .);
    } >rom

    .init_array : {
        . = ALIGN(4);
        PROVIDE_HIDDEN(__init_array_start = .);
        KEEP(*(SORT(.init_array.*)))
        KEEP(*(.init_array))
        PROVIDE_HIDDEN(__init_array_end = .);
    } >rom

    . = ALIGN(4);
    _etext = .;

    .stack (NOLOAD) : {
        . = ALIGN(256);
        __stack_guard_start__ = .;
        . = . + 256;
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

    /* Uninitialised CPU-only data: __attribute__((section(".ccmram"))); not zeroed at reset. */
    .ccmram (NOLOAD) : {
        *(.ccmram .ccmram.*)
    } >ccmram

    .ARM.attributes 0 : { *(.ARM.attributes) }
}

/* The boot address and VTOR: the table at the start of flash, aligned to its size rounded up
 * to a power of two (16 + 91 entries: 512 bytes). */
ASSERT(ADDR(.isr_vector) == ORIGIN(rom), "the vector table must start flash")
ASSERT((ADDR(.isr_vector) & 0x1FF) == 0, "the vector table must be 512-byte aligned")
ASSERT(SIZEOF(.isr_vector) == (16 + 91) * 4, "the vector table must have 107 entries")
ASSERT((__stack_guard_start__ & 0xFF) == 0 && __stack_start__ - __stack_guard_start__ == 256,
       "the stack guard must be 256 bytes aligned to 256 (one MPU region, BOARD_STACK_GUARD_LOG2)")
ASSERT((_estack & 7) == 0, "the initial stack pointer must be 8-byte aligned")
