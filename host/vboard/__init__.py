"""A virtual STM32F429 board that runs build/firmware/abc-depth.elf unchanged (issue 12).

Modules: elf (the image), core (Cortex-M4F on Unicorn: memory map, time, exceptions, WFI),
native (instruction counter, batched registers), scs (SysTick, NVIC, SCB, DBGMCU), clock (RCC,
FLASH, PWR), periph (GPIO, TIM2-5, IWDG), i2c (I2C1 and
the MS5837 behind it), usart (USART1), board (the assembly, `--check`, a debugger's access), debug_script (a debugger's
OpenOCD event handlers), loop (the plant in
the loop, the host-port comparison, the MAVLink bridge). docs/virtual_board.md says what is
modelled and from which RM0090 sections.
"""
