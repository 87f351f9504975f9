"""The alternate functions of the pins the board layer may use, from DS9405 (STM32F427xx/STM32F429xx
datasheet) table 12, "Alternate function mapping", as data of the model.

The pin check (`VirtualBoard.pins`, `abcdepth board --check`) takes the AF number a pin needs for its
function from here, not from board_config.h, so that a wrong AF number in the firmware's configuration is
caught instead of being compared with itself; the TIM3 model gives its output to a pin only in the AF that
this table names for TIM3_CH1. Only the rows of the pins that can carry the functions the firmware uses
(TIM2..5 channels for the ESC, I2C1, USART1) are transcribed; a pin or function not listed is refused.
"""
from __future__ import annotations

#: pin -> {AF number: function} (DS9405 table 12; functions outside the firmware's use left out)
AF = {
    "PA0": {1: "TIM2_CH1", 2: "TIM5_CH1", 7: "USART2_CTS"},
    "PA1": {1: "TIM2_CH2", 2: "TIM5_CH2", 7: "USART2_RTS"},
    "PA2": {1: "TIM2_CH3", 2: "TIM5_CH3", 3: "TIM9_CH1", 7: "USART2_TX"},
    "PA3": {1: "TIM2_CH4", 2: "TIM5_CH4", 3: "TIM9_CH2", 7: "USART2_RX"},
    "PA5": {1: "TIM2_CH1", 3: "TIM8_CH1N", 5: "SPI1_SCK"},
    "PA6": {1: "TIM1_BKIN", 2: "TIM3_CH1", 3: "TIM8_BKIN", 5: "SPI1_MISO", 9: "TIM13_CH1"},
    "PA7": {1: "TIM1_CH1N", 2: "TIM3_CH2", 3: "TIM8_CH1N", 5: "SPI1_MOSI", 9: "TIM14_CH1"},
    "PA9": {1: "TIM1_CH2", 4: "I2C3_SMBA", 7: "USART1_TX"},
    "PA10": {1: "TIM1_CH3", 7: "USART1_RX"},
    "PA15": {1: "TIM2_CH1", 5: "SPI1_NSS"},
    "PB0": {1: "TIM1_CH2N", 2: "TIM3_CH3", 3: "TIM8_CH2N"},
    "PB1": {1: "TIM1_CH3N", 2: "TIM3_CH4", 3: "TIM8_CH3N"},
    "PB3": {1: "TIM2_CH2", 5: "SPI1_SCK"},
    "PB4": {2: "TIM3_CH1", 5: "SPI1_MISO"},
    "PB5": {2: "TIM3_CH2", 4: "I2C1_SMBA", 5: "SPI1_MOSI"},
    "PB6": {2: "TIM4_CH1", 4: "I2C1_SCL", 7: "USART1_TX"},
    "PB7": {2: "TIM4_CH2", 4: "I2C1_SDA", 7: "USART1_RX"},
    "PB8": {2: "TIM4_CH3", 3: "TIM10_CH1", 4: "I2C1_SCL", 9: "CAN1_RX"},
    "PB9": {2: "TIM4_CH4", 3: "TIM11_CH1", 4: "I2C1_SDA", 9: "CAN1_TX"},
    "PB10": {1: "TIM2_CH3", 4: "I2C2_SCL", 7: "USART3_TX"},
    "PB11": {1: "TIM2_CH4", 4: "I2C2_SDA", 7: "USART3_RX"},
    "PC6": {2: "TIM3_CH1", 3: "TIM8_CH1", 8: "USART6_TX"},
    "PC7": {2: "TIM3_CH2", 3: "TIM8_CH2", 8: "USART6_RX"},
    "PC8": {2: "TIM3_CH3", 3: "TIM8_CH3"},
    "PC9": {2: "TIM3_CH4", 3: "TIM8_CH4", 4: "I2C3_SDA"},
    "PD12": {2: "TIM4_CH1", 7: "USART3_RTS"},
    "PD13": {2: "TIM4_CH2"},
    "PD14": {2: "TIM4_CH3"},
    "PD15": {2: "TIM4_CH4"},
}


def af_for(pin: str, function: str) -> int | None:
    """The AF number that gives `pin` the `function`, or None when the pin has no such function."""
    for af, fn in AF.get(pin, {}).items():
        if fn == function:
            return af
    return None
