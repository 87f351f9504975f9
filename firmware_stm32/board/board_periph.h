/*
 * board_periph.h - maps the instance numbers of board_config.h to register blocks, clock-enable
 * bits, interrupt numbers and handler names, and declares the helpers the board files share.
 * Board-internal: only the .c files of firmware_stm32/board include it.
 */
#ifndef BOARD_PERIPH_H
#define BOARD_PERIPH_H

#include <stdint.h>

#include "board.h"
#include "board_config.h"
#include "stm32f429_regs.h"

/* ---- ESC PWM timer: TIM2..TIM5, all on APB1 ----------------------------------------------- */
#if BOARD_PWM_TIMER == 2
#define PWM_TIM             TIM2_BASE
#define PWM_TIM_RCC_EN      RCC_APB1ENR_TIM2EN
#elif BOARD_PWM_TIMER == 3
#define PWM_TIM             TIM3_BASE
#define PWM_TIM_RCC_EN      RCC_APB1ENR_TIM3EN
#elif BOARD_PWM_TIMER == 4
#define PWM_TIM             TIM4_BASE
#define PWM_TIM_RCC_EN      RCC_APB1ENR_TIM4EN
#elif BOARD_PWM_TIMER == 5
#define PWM_TIM             TIM5_BASE
#define PWM_TIM_RCC_EN      RCC_APB1ENR_TIM5EN
#else
#error "BOARD_PWM_TIMER: supported are 2, 3, 4, 5 (general-purpose timers on APB1)"
#endif
#if BOARD_PWM_CHANNEL < 1 || BOARD_PWM_CHANNEL > 4
#error "BOARD_PWM_CHANNEL must be 1..4"
#endif

/* ---- Microsecond clock: a 32-bit timer ------------------------------------------------------ */
#if BOARD_MICROS_TIMER == 2
#define MICROS_TIM          TIM2_BASE
#define MICROS_TIM_RCC_EN   RCC_APB1ENR_TIM2EN
#elif BOARD_MICROS_TIMER == 5
#define MICROS_TIM          TIM5_BASE
#define MICROS_TIM_RCC_EN   RCC_APB1ENR_TIM5EN
#else
#error "BOARD_MICROS_TIMER: supported are 2 and 5 (the 32-bit timers)"
#endif

/* ---- I2C ---------------------------------------------------------------------------------- */
#if BOARD_I2C_INSTANCE == 1
#define I2C_DEV             I2C1_BASE
#define I2C_RCC_EN          RCC_APB1ENR_I2C1EN
#define I2C_RCC_RST         RCC_APB1RSTR_I2C1RST
#elif BOARD_I2C_INSTANCE == 2
#define I2C_DEV             I2C2_BASE
#define I2C_RCC_EN          RCC_APB1ENR_I2C2EN
#define I2C_RCC_RST         RCC_APB1RSTR_I2C2RST
#elif BOARD_I2C_INSTANCE == 3
#define I2C_DEV             I2C3_BASE
#define I2C_RCC_EN          RCC_APB1ENR_I2C3EN
#define I2C_RCC_RST         RCC_APB1RSTR_I2C3RST
#else
#error "BOARD_I2C_INSTANCE must be 1, 2 or 3"
#endif

/* ---- USART: register block, APB, clock enable, IRQ, handler name ----------------------------- */
#if BOARD_UART_USART == 1
#define UART_DEV            USART1_BASE
#define UART_ON_APB2        1
#define UART_RCC_EN         RCC_APB2ENR_USART1EN
#define UART_IRQN           USART1_IRQn
#define UART_IRQ_HANDLER    USART1_IRQHandler
#elif BOARD_UART_USART == 2
#define UART_DEV            USART2_BASE
#define UART_ON_APB2        0
#define UART_RCC_EN         RCC_APB1ENR_USART2EN
#define UART_IRQN           USART2_IRQn
#define UART_IRQ_HANDLER    USART2_IRQHandler
#elif BOARD_UART_USART == 3
#define UART_DEV            USART3_BASE
#define UART_ON_APB2        0
#define UART_RCC_EN         RCC_APB1ENR_USART3EN
#define UART_IRQN           USART3_IRQn
#define UART_IRQ_HANDLER    USART3_IRQHandler
#elif BOARD_UART_USART == 6
#define UART_DEV            USART6_BASE
#define UART_ON_APB2        1
#define UART_RCC_EN         RCC_APB2ENR_USART6EN
#define UART_IRQN           USART6_IRQn
#define UART_IRQ_HANDLER    USART6_IRQHandler
#else
#error "BOARD_UART_USART must be 1, 2, 3 or 6"
#endif

/* ---- Shared helpers (board.c) ---------------------------------------------------------------- */

/* Set bit(s) in an RCC enable register and read it back (RM0090 / errata ES0206: the first access
 * to a peripheral must wait until its clock is on; the read-back provides the delay). */
void board_rcc_enable(volatile uint32_t *enr, uint32_t bits);

/* Configure pin (port 0 = A .., pin 0..15): mode GPIO_MODE_*, otype GPIO_OTYPE_*, speed
 * GPIO_OSPEED_*, pupd GPIO_PUPD_*, af 0..15 (used in GPIO_MODE_AF only). Enables the port clock. */
void board_gpio_setup(uint32_t port, uint32_t pin, uint32_t mode, uint32_t otype, uint32_t speed,
                      uint32_t pupd, uint32_t af);

/* Enable interrupt irq in the NVIC at priority prio (0 = most urgent .. 15). */
void board_nvic_enable(uint32_t irq, uint32_t prio);

/* Busy-wait at least us microseconds on board_micros(); also bounded by a poll count. */
void board_delay_us(uint32_t us);

/* Counters shared by the board files, reported by board_diag (board.c). Written from the main
 * loop, except the uart_rx_* counters, which the USART interrupt writes (32-bit, atomic). */
extern volatile board_diag_t g_board_diag;

/* Interrupt handlers defined by the board (startup.c gives weak defaults for all others). */
void SysTick_Handler(void);
void UART_IRQ_HANDLER(void);

#endif /* BOARD_PERIPH_H */
