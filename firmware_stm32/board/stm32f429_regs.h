/*
 * stm32f429_regs.h - the STM32F429 registers the board layer uses, and nothing else.
 *
 * Written for this project from RM0090 (STM32F42xxx/43xxx reference manual) and the
 * ARMv7-M Architecture Reference Manual / Cortex-M4 generic user guide; no vendor or CMSIS
 * code. Register and bit names are the datasheet names (as CMSIS stm32f429xx.h also spells
 * them), in the libopencm3 shape:
 *
 *   - a register is an lvalue macro: RCC_CR, or TIM_CCMR1(TIM3_BASE) for multi-instance blocks;
 *   - a one-bit field is its bit value: RCC_CR_HSEON;
 *   - a multi-bit field has NAME_SHIFT, NAME_MASK (in place) and NAME(v) (in place, masked),
 *     plus named values where the manual names them: RCC_CFGR_PPRE1_DIV4.
 *
 * Code changes a register with one read, local edits, and one write:
 *
 *   uint32_t reg = RCC_CFGR;
 *   reg &= ~(RCC_CFGR_PPRE1_MASK | RCC_CFGR_PPRE2_MASK);
 *   reg |= RCC_CFGR_PPRE1_DIV4 | RCC_CFGR_PPRE2_DIV2;
 *   RCC_CFGR = reg;
 *
 * Only the board layer (firmware_stm32/board/) includes this file.
 */
#ifndef STM32F429_REGS_H
#define STM32F429_REGS_H

#include <stdint.h>

#define MMIO32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))
#define MMIO8(addr)  (*(volatile uint8_t *)(uintptr_t)(addr))

/* ======================================================================================
 * Memory map (RM0090 section 2.3, table 1)
 * ====================================================================================== */
#define FLASH_BASE          0x08000000u   /* main flash, 1 MB on the STM32F429IGT6 */
#define CCMRAM_BASE         0x10000000u   /* 64 KB core-coupled RAM (D-bus only, no DMA) */
#define SRAM_BASE           0x20000000u   /* SRAM1 112 KB + SRAM2 16 KB + SRAM3 64 KB */
#define PERIPH_BASE         0x40000000u

/* APB1 */
#define TIM2_BASE           0x40000000u
#define TIM3_BASE           0x40000400u
#define TIM11_BASE          0x40014800u   /* APB2; CH1 can capture HSE_RTC (TIM11_OR, RM0090 19.6) */
#define TIM4_BASE           0x40000800u
#define TIM5_BASE           0x40000C00u
#define IWDG_BASE           0x40003000u
#define USART2_BASE         0x40004400u
#define USART3_BASE         0x40004800u
#define I2C1_BASE           0x40005400u
#define I2C2_BASE           0x40005800u
#define I2C3_BASE           0x40005C00u
#define PWR_BASE            0x40007000u
/* APB2 */
#define TIM1_BASE           0x40010000u
#define TIM8_BASE           0x40010400u
#define USART1_BASE         0x40011000u
#define USART6_BASE         0x40011400u
/* AHB1 */
#define GPIO_BASE(n)        (0x40020000u + 0x400u * (uint32_t)(n))   /* n = 0 (A) .. 10 (K) */
#define GPIOA_BASE          GPIO_BASE(0)
#define GPIOB_BASE          GPIO_BASE(1)
#define GPIOC_BASE          GPIO_BASE(2)
#define RCC_BASE            0x40023800u
#define FLASH_R_BASE        0x40023C00u   /* flash interface registers */

/* Cortex-M4 private peripherals */
#define SCS_BASE            0xE000E000u
#define SYSTICK_BASE        0xE000E010u
#define NVIC_BASE           0xE000E100u
#define SCB_BASE            0xE000ED00u
#define DBGMCU_BASE         0xE0042000u

/* ======================================================================================
 * RCC (RM0090 section 6.3)
 * ====================================================================================== */
#define RCC_CR              MMIO32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR         MMIO32(RCC_BASE + 0x04u)
#define RCC_CFGR            MMIO32(RCC_BASE + 0x08u)
#define RCC_CIR             MMIO32(RCC_BASE + 0x0Cu)
#define RCC_AHB1RSTR        MMIO32(RCC_BASE + 0x10u)
#define RCC_APB1RSTR        MMIO32(RCC_BASE + 0x20u)
#define RCC_APB2RSTR        MMIO32(RCC_BASE + 0x24u)
#define RCC_AHB1ENR         MMIO32(RCC_BASE + 0x30u)
#define RCC_APB1ENR         MMIO32(RCC_BASE + 0x40u)
#define RCC_APB2ENR         MMIO32(RCC_BASE + 0x44u)
#define RCC_CSR             MMIO32(RCC_BASE + 0x74u)

/* RCC_CR */
#define RCC_CR_HSION        (1u << 0)
#define RCC_CR_HSIRDY       (1u << 1)
#define RCC_CR_HSEON        (1u << 16)
#define RCC_CR_HSERDY       (1u << 17)
#define RCC_CR_HSEBYP       (1u << 18)
#define RCC_CR_CSSON        (1u << 19)
#define RCC_CR_PLLON        (1u << 24)
#define RCC_CR_PLLRDY       (1u << 25)

/* RCC_CIR (RM0090 6.3.4): the clock security system flag and its clear bit */
#define RCC_CIR_CSSF        (1u << 7)
#define RCC_CIR_CSSC        (1u << 23)

/* RCC_PLLCFGR: field encodings are in board_calc.h (pure arithmetic); masks here. */
#define RCC_PLLCFGR_PLLM_SHIFT   0
#define RCC_PLLCFGR_PLLM_MASK    (0x3Fu << RCC_PLLCFGR_PLLM_SHIFT)
#define RCC_PLLCFGR_PLLN_SHIFT   6
#define RCC_PLLCFGR_PLLN_MASK    (0x1FFu << RCC_PLLCFGR_PLLN_SHIFT)
#define RCC_PLLCFGR_PLLP_SHIFT   16
#define RCC_PLLCFGR_PLLP_MASK    (0x3u << RCC_PLLCFGR_PLLP_SHIFT)
#define RCC_PLLCFGR_PLLSRC       (1u << 22)          /* 1 = HSE, 0 = HSI */
#define RCC_PLLCFGR_PLLQ_SHIFT   24
#define RCC_PLLCFGR_PLLQ_MASK    (0xFu << RCC_PLLCFGR_PLLQ_SHIFT)
/* Every field the board writes; the other bits are reserved and kept at their reset value. */
#define RCC_PLLCFGR_FIELDS_MASK  (RCC_PLLCFGR_PLLM_MASK | RCC_PLLCFGR_PLLN_MASK | \
                                  RCC_PLLCFGR_PLLP_MASK | RCC_PLLCFGR_PLLSRC | \
                                  RCC_PLLCFGR_PLLQ_MASK)

/* RCC_CFGR */
#define RCC_CFGR_SW_SHIFT        0
#define RCC_CFGR_SW_MASK         (0x3u << RCC_CFGR_SW_SHIFT)
#define RCC_CFGR_SW_HSI          (0x0u << RCC_CFGR_SW_SHIFT)
#define RCC_CFGR_SW_HSE          (0x1u << RCC_CFGR_SW_SHIFT)
#define RCC_CFGR_SW_PLL          (0x2u << RCC_CFGR_SW_SHIFT)
#define RCC_CFGR_SWS_SHIFT       2
#define RCC_CFGR_SWS_MASK        (0x3u << RCC_CFGR_SWS_SHIFT)
#define RCC_CFGR_SWS_HSI         (0x0u << RCC_CFGR_SWS_SHIFT)
#define RCC_CFGR_SWS_HSE         (0x1u << RCC_CFGR_SWS_SHIFT)
#define RCC_CFGR_SWS_PLL         (0x2u << RCC_CFGR_SWS_SHIFT)
#define RCC_CFGR_HPRE_SHIFT      4
#define RCC_CFGR_HPRE_MASK       (0xFu << RCC_CFGR_HPRE_SHIFT)
#define RCC_CFGR_HPRE(v)         (((uint32_t)(v) << RCC_CFGR_HPRE_SHIFT) & RCC_CFGR_HPRE_MASK)
#define RCC_CFGR_PPRE1_SHIFT     10
#define RCC_CFGR_PPRE1_MASK      (0x7u << RCC_CFGR_PPRE1_SHIFT)
#define RCC_CFGR_PPRE1(v)        (((uint32_t)(v) << RCC_CFGR_PPRE1_SHIFT) & RCC_CFGR_PPRE1_MASK)
#define RCC_CFGR_PPRE1_DIV4      RCC_CFGR_PPRE1(0x5u)
#define RCC_CFGR_PPRE2_SHIFT     13
#define RCC_CFGR_PPRE2_MASK      (0x7u << RCC_CFGR_PPRE2_SHIFT)
#define RCC_CFGR_PPRE2(v)        (((uint32_t)(v) << RCC_CFGR_PPRE2_SHIFT) & RCC_CFGR_PPRE2_MASK)
#define RCC_CFGR_PPRE2_DIV2      RCC_CFGR_PPRE2(0x4u)
#define RCC_CFGR_RTCPRE_SHIFT    16           /* HSE_RTC = HSE / RTCPRE (2..31; 0, 1: no clock) */
#define RCC_CFGR_RTCPRE_MASK     (0x1Fu << RCC_CFGR_RTCPRE_SHIFT)
#define RCC_CFGR_RTCPRE(v)       (((uint32_t)(v) << RCC_CFGR_RTCPRE_SHIFT) & RCC_CFGR_RTCPRE_MASK)

/* RCC_AHB1ENR */
#define RCC_AHB1ENR_GPIOEN(n)    (1u << (n))         /* GPIOAEN (bit 0) .. GPIOKEN (bit 10) */

/* RCC_APB1ENR / RCC_APB1RSTR (same bit positions) */
#define RCC_APB1ENR_TIM2EN       (1u << 0)
#define RCC_APB1ENR_TIM3EN       (1u << 1)
#define RCC_APB1ENR_TIM4EN       (1u << 2)
#define RCC_APB1ENR_TIM5EN       (1u << 3)
#define RCC_APB1ENR_USART2EN     (1u << 17)
#define RCC_APB1ENR_USART3EN     (1u << 18)
#define RCC_APB1ENR_I2C1EN       (1u << 21)
#define RCC_APB1ENR_I2C2EN       (1u << 22)
#define RCC_APB1ENR_I2C3EN       (1u << 23)
#define RCC_APB1ENR_PWREN        (1u << 28)
#define RCC_APB1RSTR_I2C1RST     (1u << 21)
#define RCC_APB1RSTR_I2C2RST     (1u << 22)
#define RCC_APB1RSTR_I2C3RST     (1u << 23)

/* RCC_APB2ENR */
#define RCC_APB2ENR_USART1EN     (1u << 4)
#define RCC_APB2ENR_TIM11EN      (1u << 18)
#define RCC_APB2ENR_USART6EN     (1u << 5)

/* RCC_CSR */
#define RCC_CSR_LSION            (1u << 0)
#define RCC_CSR_LSIRDY           (1u << 1)
#define RCC_CSR_RMVF             (1u << 24)
#define RCC_CSR_BORRSTF          (1u << 25)
#define RCC_CSR_PINRSTF          (1u << 26)
#define RCC_CSR_PORRSTF          (1u << 27)
#define RCC_CSR_SFTRSTF          (1u << 28)
#define RCC_CSR_IWDGRSTF         (1u << 29)
#define RCC_CSR_WWDGRSTF         (1u << 30)
#define RCC_CSR_LPWRRSTF         (1u << 31)

/* ======================================================================================
 * FLASH interface (RM0090 section 3.9)
 * ====================================================================================== */
#define FLASH_ACR                MMIO32(FLASH_R_BASE + 0x00u)
#define FLASH_ACR_LATENCY_SHIFT  0
#define FLASH_ACR_LATENCY_MASK   (0xFu << FLASH_ACR_LATENCY_SHIFT)
#define FLASH_ACR_LATENCY(v)     (((uint32_t)(v) << FLASH_ACR_LATENCY_SHIFT) & FLASH_ACR_LATENCY_MASK)
#define FLASH_ACR_PRFTEN         (1u << 8)
#define FLASH_ACR_ICEN           (1u << 9)
#define FLASH_ACR_DCEN           (1u << 10)
#define FLASH_ACR_ICRST          (1u << 11)   /* write only while ICEN = 0 (RM0090 3.9.1) */
#define FLASH_ACR_DCRST          (1u << 12)   /* write only while DCEN = 0 */
#define FLASH_OPTCR              MMIO32(FLASH_R_BASE + 0x14u)
#define FLASH_OPTCR_WDG_SW       (1u << 5)    /* option byte: 0 = hardware watchdog (IWDG on from reset) */
#define FLASH_OPTCR_DB1M         (1u << 30)   /* option byte: 1 MB parts in two banks of 512 KB (RM0090 3.9.10) */
#define FLASH_SIZE_KB            (*(volatile const uint16_t *)0x1FFF7A22u)  /* F_SIZE (RM0090 39.2) */
#define FLASH_OPTCR_OPTLOCK      (1u << 0)    /* set: OPTCR locked (reset value 1; OPTKEYR clears it, RM0090 3.7.2) */
#define FLASH_OPTCR_OPTSTRT      (1u << 1)    /* program the option bytes from OPTCR (BSY meanwhile) */
#define FLASH_OPTCR_BOR_LEV_MASK (3u << 2)    /* BOR_LEV: 00 level 3 (2.70-3.60 V) ... 11 off (factory) */
#define FLASH_OPTCR_BOR_LEV3     (0u << 2)
#define FLASH_OPTKEYR            MMIO32(FLASH_R_BASE + 0x08u)
#define FLASH_OPTKEY1            0x08192A3Bu  /* FLASH_OPTKEYR unlock sequence (RM0090 3.7.2) */
#define FLASH_OPTKEY2            0x4C5D6E7Fu
#define FLASH_KEYR               MMIO32(FLASH_R_BASE + 0x04u)
#define FLASH_SR                 MMIO32(FLASH_R_BASE + 0x0Cu)
#define FLASH_CR                 MMIO32(FLASH_R_BASE + 0x10u)
#define FLASH_KEY1               0x45670123u  /* FLASH_KEYR unlock sequence (RM0090 3.7.2) */
#define FLASH_KEY2               0xCDEF89ABu
#define FLASH_SR_EOP             (1u << 0)
#define FLASH_SR_OPERR           (1u << 1)
#define FLASH_SR_WRPERR          (1u << 4)
#define FLASH_SR_PGAERR          (1u << 5)
#define FLASH_SR_PGPERR          (1u << 6)
#define FLASH_SR_PGSERR          (1u << 7)
#define FLASH_SR_BSY             (1u << 16)
#define FLASH_SR_ERRORS          (FLASH_SR_OPERR | FLASH_SR_WRPERR | FLASH_SR_PGAERR | FLASH_SR_PGPERR | FLASH_SR_PGSERR)
#define FLASH_CR_PG              (1u << 0)
#define FLASH_CR_SER             (1u << 1)
#define FLASH_CR_SNB_SHIFT       3            /* SNB[4:0], bits 7:3 */
#define FLASH_CR_SNB_MASK        (0x1Fu << FLASH_CR_SNB_SHIFT)
#define FLASH_CR_PSIZE_X32       (2u << 8)    /* program parallelism x32 (2.7-3.6 V) */
#define FLASH_CR_PSIZE_MASK      (3u << 8)
#define FLASH_CR_STRT            (1u << 16)
#define FLASH_CR_LOCK            (1u << 31)

/* ======================================================================================
 * PWR (RM0090 section 5.4, STM32F42xxx/43xxx variant with over-drive)
 * ====================================================================================== */
#define PWR_CR                   MMIO32(PWR_BASE + 0x00u)
#define PWR_CSR                  MMIO32(PWR_BASE + 0x04u)
#define PWR_CR_VOS_SHIFT         14
#define PWR_CR_VOS_MASK          (0x3u << PWR_CR_VOS_SHIFT)
#define PWR_CR_VOS_SCALE1        (0x3u << PWR_CR_VOS_SHIFT)
#define PWR_CR_ODEN              (1u << 16)
#define PWR_CR_ODSWEN            (1u << 17)
#define PWR_CSR_VOSRDY           (1u << 14)
#define PWR_CSR_ODRDY            (1u << 16)
#define PWR_CSR_ODSWRDY          (1u << 17)

/* ======================================================================================
 * GPIO (RM0090 section 8.4)
 * ====================================================================================== */
#define GPIO_MODER(base)         MMIO32((base) + 0x00u)
#define GPIO_OTYPER(base)        MMIO32((base) + 0x04u)
#define GPIO_OSPEEDR(base)       MMIO32((base) + 0x08u)
#define GPIO_PUPDR(base)         MMIO32((base) + 0x0Cu)
#define GPIO_IDR(base)           MMIO32((base) + 0x10u)
#define GPIO_ODR(base)           MMIO32((base) + 0x14u)
#define GPIO_BSRR(base)          MMIO32((base) + 0x18u)
#define GPIO_AFRL(base)          MMIO32((base) + 0x20u)
#define GPIO_AFRH(base)          MMIO32((base) + 0x24u)

/* Two-bit fields of pin p (MODER, OSPEEDR, PUPDR) */
#define GPIO_MODE_MASK(p)        (0x3u << (2u * (uint32_t)(p)))
#define GPIO_MODE(p, v)          (((uint32_t)(v) & 0x3u) << (2u * (uint32_t)(p)))
#define GPIO_MODE_INPUT          0x0u
#define GPIO_MODE_OUTPUT         0x1u
#define GPIO_MODE_AF             0x2u
#define GPIO_MODE_ANALOG         0x3u
#define GPIO_OTYPE_PP            0x0u
#define GPIO_OTYPE_OD            0x1u
#define GPIO_OSPEED_LOW          0x0u
#define GPIO_OSPEED_MEDIUM       0x1u
#define GPIO_OSPEED_FAST         0x2u
#define GPIO_OSPEED_HIGH         0x3u
#define GPIO_PUPD_NONE           0x0u
#define GPIO_PUPD_PULLUP         0x1u
#define GPIO_PUPD_PULLDOWN       0x2u
/* Four-bit alternate function field of pin p in AFRL (p < 8) or AFRH (p - 8) */
#define GPIO_AFR_MASK(p)         (0xFu << (4u * ((uint32_t)(p) & 7u)))
#define GPIO_AFR(p, af)          (((uint32_t)(af) & 0xFu) << (4u * ((uint32_t)(p) & 7u)))
/* BSRR: BSy sets, BRy resets pin y, atomically */
#define GPIO_BSRR_BS(p)          (1u << (uint32_t)(p))
#define GPIO_BSRR_BR(p)          (1u << (16u + (uint32_t)(p)))

/* ======================================================================================
 * General-purpose timers TIM2..TIM5 (RM0090 section 18.4)
 * ====================================================================================== */
#define TIM_CR1(base)            MMIO32((base) + 0x00u)
#define TIM_CR2(base)            MMIO32((base) + 0x04u)
#define TIM_SMCR(base)           MMIO32((base) + 0x08u)
#define TIM_DIER(base)           MMIO32((base) + 0x0Cu)
#define TIM_SR(base)             MMIO32((base) + 0x10u)
#define TIM_EGR(base)            MMIO32((base) + 0x14u)
#define TIM_CCMR1(base)          MMIO32((base) + 0x18u)
#define TIM_CCMR2(base)          MMIO32((base) + 0x1Cu)
#define TIM_CCER(base)           MMIO32((base) + 0x20u)
#define TIM_CNT(base)            MMIO32((base) + 0x24u)
#define TIM_PSC(base)            MMIO32((base) + 0x28u)
#define TIM_ARR(base)            MMIO32((base) + 0x2Cu)
#define TIM_OR(base)             MMIO32((base) + 0x50u)   /* TIM11_OR: TI1_RMP bits 1:0 */
#define TIM11_OR_TI1_RMP_HSE_RTC  (2u << 0)   /* 10: HSE_RTC on TIM11_CH1; 00, 01, 11: the GPIO (ST's HAL TIM_TIM11_HSE) */
#define TIM_SR_CC1IF             (1u << 1)
#define TIM_CCER_CC1E            (1u << 0)
#define TIM_CCMR1_CC1S_TI1       (1u << 0)    /* CC1 input, IC1 on TI1 */
#define TIM_CCMR1_IC1PSC_8       (3u << 2)    /* capture every 8 events */
#define TIM_CCR(base, ch)        MMIO32((base) + 0x34u + 4u * ((uint32_t)(ch) - 1u))  /* ch 1..4 */

/* TIMx_CR1 */
#define TIM_CR1_CEN              (1u << 0)
#define TIM_CR1_UDIS             (1u << 1)
#define TIM_CR1_URS              (1u << 2)
#define TIM_CR1_OPM              (1u << 3)
#define TIM_CR1_DIR              (1u << 4)
#define TIM_CR1_CMS_MASK         (0x3u << 5)
#define TIM_CR1_ARPE             (1u << 7)
#define TIM_CR1_CKD_MASK         (0x3u << 8)
/* TIMx_EGR */
#define TIM_EGR_UG               (1u << 0)
/* TIMx_CCMR1/2, output compare mode. Channel 1/3 in bits 7:0, channel 2/4 in bits 15:8:
 * OCxM_SHIFT etc. take the channel (1..4) and give the bit position inside its CCMR. */
#define TIM_CCMR_REG_SHIFT(ch)   (8u * (((uint32_t)(ch) - 1u) & 1u))
#define TIM_CCMR_CCS_MASK(ch)    (0x3u << TIM_CCMR_REG_SHIFT(ch))        /* CCxS: 00 = output */
#define TIM_CCMR_OCFE(ch)        (1u << (2u + TIM_CCMR_REG_SHIFT(ch)))
#define TIM_CCMR_OCPE(ch)        (1u << (3u + TIM_CCMR_REG_SHIFT(ch)))   /* preload enable */
#define TIM_CCMR_OCM_MASK(ch)    (0x7u << (4u + TIM_CCMR_REG_SHIFT(ch)))
#define TIM_CCMR_OCM(ch, v)      (((uint32_t)(v) & 0x7u) << (4u + TIM_CCMR_REG_SHIFT(ch)))
#define TIM_CCMR_OCM_PWM1        0x6u                                      /* OCxM = 110 */
#define TIM_CCMR_OCCE(ch)        (1u << (7u + TIM_CCMR_REG_SHIFT(ch)))
/* TIMx_CCER: CCxE, CCxP, CCxNP of channel ch (1..4) */
#define TIM_CCER_CCE(ch)         (1u << (4u * ((uint32_t)(ch) - 1u)))
#define TIM_CCER_CCP(ch)         (1u << (4u * ((uint32_t)(ch) - 1u) + 1u))
#define TIM_CCER_CCNP(ch)        (1u << (4u * ((uint32_t)(ch) - 1u) + 3u))

/* ======================================================================================
 * I2C (RM0090 section 27.6)
 * ====================================================================================== */
#define I2C_CR1(base)            MMIO32((base) + 0x00u)
#define I2C_CR2(base)            MMIO32((base) + 0x04u)
#define I2C_OAR1(base)           MMIO32((base) + 0x08u)
#define I2C_DR(base)             MMIO32((base) + 0x10u)
#define I2C_SR1(base)            MMIO32((base) + 0x14u)
#define I2C_SR2(base)            MMIO32((base) + 0x18u)
#define I2C_CCR(base)            MMIO32((base) + 0x1Cu)
#define I2C_TRISE(base)          MMIO32((base) + 0x20u)
#define I2C_FLTR(base)           MMIO32((base) + 0x24u)

/* I2C_CR1 */
#define I2C_CR1_PE               (1u << 0)
#define I2C_CR1_SMBUS            (1u << 1)
#define I2C_CR1_NOSTRETCH        (1u << 7)
#define I2C_CR1_START            (1u << 8)
#define I2C_CR1_STOP             (1u << 9)
#define I2C_CR1_ACK              (1u << 10)
#define I2C_CR1_POS              (1u << 11)
#define I2C_CR1_SWRST            (1u << 15)
/* I2C_CR2 */
#define I2C_CR2_FREQ_SHIFT       0
#define I2C_CR2_FREQ_MASK        (0x3Fu << I2C_CR2_FREQ_SHIFT)
#define I2C_CR2_FREQ(v)          (((uint32_t)(v) << I2C_CR2_FREQ_SHIFT) & I2C_CR2_FREQ_MASK)
#define I2C_CR2_ITERREN          (1u << 8)
#define I2C_CR2_ITEVTEN          (1u << 9)
#define I2C_CR2_ITBUFEN          (1u << 10)
/* I2C_SR1 (error flags are rc_w0: write 0 to clear, 1 leaves them) */
#define I2C_SR1_SB               (1u << 0)
#define I2C_SR1_ADDR             (1u << 1)
#define I2C_SR1_BTF              (1u << 2)
#define I2C_SR1_STOPF            (1u << 4)
#define I2C_SR1_RXNE             (1u << 6)
#define I2C_SR1_TXE              (1u << 7)
#define I2C_SR1_BERR             (1u << 8)
#define I2C_SR1_ARLO             (1u << 9)
#define I2C_SR1_AF               (1u << 10)
#define I2C_SR1_OVR              (1u << 11)
#define I2C_SR1_PECERR           (1u << 12)
#define I2C_SR1_TIMEOUT          (1u << 14)
#define I2C_SR1_SMBALERT         (1u << 15)
#define I2C_SR1_ERRORS           (I2C_SR1_BERR | I2C_SR1_ARLO | I2C_SR1_AF | I2C_SR1_OVR | \
                                  I2C_SR1_PECERR | I2C_SR1_TIMEOUT | I2C_SR1_SMBALERT)
/* I2C_SR2 */
#define I2C_SR2_MSL              (1u << 0)
#define I2C_SR2_BUSY             (1u << 1)
#define I2C_SR2_TRA              (1u << 2)
/* I2C_CCR: field encodings (CCR, DUTY, F/S) are in board_calc.h */
#define I2C_CCR_CCR_MASK         0xFFFu
#define I2C_CCR_DUTY             (1u << 14)
#define I2C_CCR_FS               (1u << 15)
/* I2C_TRISE */
#define I2C_TRISE_MASK           0x3Fu

/* ======================================================================================
 * USART (RM0090 section 30.6)
 * ====================================================================================== */
#define USART_SR(base)           MMIO32((base) + 0x00u)
#define USART_DR(base)           MMIO32((base) + 0x04u)
#define USART_BRR(base)          MMIO32((base) + 0x08u)
#define USART_CR1(base)          MMIO32((base) + 0x0Cu)
#define USART_CR2(base)          MMIO32((base) + 0x10u)
#define USART_CR3(base)          MMIO32((base) + 0x14u)

/* USART_SR */
#define USART_SR_PE              (1u << 0)
#define USART_SR_FE              (1u << 1)
#define USART_SR_NF              (1u << 2)
#define USART_SR_ORE             (1u << 3)
#define USART_SR_IDLE            (1u << 4)
#define USART_SR_RXNE            (1u << 5)
#define USART_SR_TC              (1u << 6)
#define USART_SR_TXE             (1u << 7)
/* USART_CR1 */
#define USART_CR1_RE             (1u << 2)
#define USART_CR1_TE             (1u << 3)
#define USART_CR1_IDLEIE         (1u << 4)
#define USART_CR1_RXNEIE         (1u << 5)
#define USART_CR1_TCIE           (1u << 6)
#define USART_CR1_TXEIE          (1u << 7)
#define USART_CR1_PEIE           (1u << 8)
#define USART_CR1_PS             (1u << 9)
#define USART_CR1_PCE            (1u << 10)
#define USART_CR1_M              (1u << 12)
#define USART_CR1_UE             (1u << 13)
#define USART_CR1_OVER8          (1u << 15)
/* USART_CR2 */
#define USART_CR2_STOP_MASK      (0x3u << 12)         /* 00 = 1 stop bit */

/* ======================================================================================
 * IWDG (RM0090 section 21.4)
 * ====================================================================================== */
#define IWDG_KR                  MMIO32(IWDG_BASE + 0x00u)
#define IWDG_PR                  MMIO32(IWDG_BASE + 0x04u)
#define IWDG_RLR                 MMIO32(IWDG_BASE + 0x08u)
#define IWDG_SR                  MMIO32(IWDG_BASE + 0x0Cu)
#define IWDG_KR_START            0xCCCCu
#define IWDG_KR_UNLOCK           0x5555u
#define IWDG_KR_RELOAD           0xAAAAu
#define IWDG_PR_MASK             0x7u
#define IWDG_RLR_MASK            0xFFFu
#define IWDG_SR_PVU              (1u << 0)
#define IWDG_SR_RVU              (1u << 1)

/* ======================================================================================
 * DBGMCU (RM0090 section 38.16)
 * ====================================================================================== */
#define DBGMCU_APB1_FZ           MMIO32(DBGMCU_BASE + 0x08u)
#define DBGMCU_APB1_FZ_DBG_IWDG_STOP (1u << 12)
#define DBGMCU_APB1_FZ_DBG_TIM(n)    (1u << ((uint32_t)(n) - 2u))   /* DBG_TIM2_STOP (bit 0) .. TIM5 (bit 3) */

/* ======================================================================================
 * Cortex-M4 core: SysTick, NVIC, SCB (ARMv7-M ARM B3.2-B3.4)
 * ====================================================================================== */
#define SYST_CSR                 MMIO32(SYSTICK_BASE + 0x00u)   /* CMSIS SysTick->CTRL */
#define SYST_RVR                 MMIO32(SYSTICK_BASE + 0x04u)   /* CMSIS SysTick->LOAD */
#define SYST_CVR                 MMIO32(SYSTICK_BASE + 0x08u)   /* CMSIS SysTick->VAL  */
#define SYST_CSR_ENABLE          (1u << 0)
#define SYST_CSR_TICKINT         (1u << 1)
#define SYST_CSR_CLKSOURCE       (1u << 2)                      /* 1 = processor clock */
#define SYST_CSR_COUNTFLAG       (1u << 16)
#define SYST_RVR_RELOAD_MASK     0x00FFFFFFu

#define NVIC_ISER(n)             MMIO32(NVIC_BASE + 0x000u + 4u * (uint32_t)(n))
#define NVIC_ICER(n)             MMIO32(NVIC_BASE + 0x080u + 4u * (uint32_t)(n))
#define NVIC_ICPR(n)             MMIO32(NVIC_BASE + 0x180u + 4u * (uint32_t)(n))
#define NVIC_IPR(irq)            MMIO8(NVIC_BASE + 0x300u + (uint32_t)(irq))  /* byte per IRQ */
#define NVIC_PRIO_BITS           4u                             /* STM32F4: 16 levels, bits 7:4 */

#define SCB_VTOR                 MMIO32(SCB_BASE + 0x08u)
#define SCB_AIRCR                MMIO32(SCB_BASE + 0x0Cu)
#define SCB_SHPR3                MMIO32(SCB_BASE + 0x20u)        /* PendSV 23:16, SysTick 31:24 */
#define SCB_SHPR3_PRI_15_SHIFT   24
#define SCB_SHPR3_PRI_15_MASK    (0xFFu << SCB_SHPR3_PRI_15_SHIFT)
#define SCB_SHCSR                MMIO32(SCB_BASE + 0x24u)
#define SCB_SHCSR_MEMFAULTENA    (1u << 16)
#define SCB_CFSR                 MMIO32(SCB_BASE + 0x28u)        /* MMFSR 7:0, BFSR 15:8, UFSR 31:16 */
#define SCB_CFSR_MSTKERR         (1u << 4)
#define SCB_AIRCR_VECTKEY        (0x05FAu << 16)
#define SCB_AIRCR_SYSRESETREQ    (1u << 2)
#define SCB_CPACR                MMIO32(SCB_BASE + 0x88u)
#define SCB_CPACR_CP10_SHIFT     20
#define SCB_CPACR_CP10_MASK      (0x3u << SCB_CPACR_CP10_SHIFT)
#define SCB_CPACR_CP10_FULL      (0x3u << SCB_CPACR_CP10_SHIFT)
#define SCB_CPACR_CP11_SHIFT     22
#define SCB_CPACR_CP11_MASK      (0x3u << SCB_CPACR_CP11_SHIFT)
#define SCB_CPACR_CP11_FULL      (0x3u << SCB_CPACR_CP11_SHIFT)

/* MPU (ARMv7-M ARM B3.5, PM0214 section 4.5) */
#define MPU_CTRL                 MMIO32(0xE000ED94u)
#define MPU_RNR                  MMIO32(0xE000ED98u)
#define MPU_RBAR                 MMIO32(0xE000ED9Cu)
#define MPU_RASR                 MMIO32(0xE000EDA0u)
#define MPU_CTRL_ENABLE          (1u << 0)
#define MPU_CTRL_HFNMIENA        (1u << 1)                      /* 0: MPU off in HardFault and NMI */
#define MPU_CTRL_PRIVDEFENA      (1u << 2)                      /* default map for privileged code */
#define MPU_RASR_ENABLE          (1u << 0)
#define MPU_RASR_SIZE(log2)      ((((uint32_t)(log2) - 1u) & 0x1Fu) << 1)   /* region 2^log2 bytes */
#define MPU_RASR_AP_NONE         (0x0u << 24)                   /* no access, privileged or not */
#define MPU_RASR_XN              (1u << 28)

/* ======================================================================================
 * Interrupt numbers used (RM0090 table 62; position in the vector table = 16 + n)
 * ====================================================================================== */
#define TIM2_IRQn                28
#define TIM3_IRQn                29
#define TIM4_IRQn                30
#define I2C1_EV_IRQn             31
#define I2C1_ER_IRQn             32
#define USART1_IRQn              37
#define USART2_IRQn              38
#define USART3_IRQn              39
#define TIM5_IRQn                50
#define USART6_IRQn              71
#define BOARD_IRQ_COUNT          91                              /* 0 .. 90 (DMA2D) */

/* ======================================================================================
 * Core intrinsics (GCC inline assembly)
 * ====================================================================================== */
static inline void cpu_dsb(void) { __asm volatile ("dsb 0xF" ::: "memory"); }
static inline void cpu_isb(void) { __asm volatile ("isb 0xF" ::: "memory"); }
static inline void cpu_nop(void) { __asm volatile ("nop"); }

/* Mask interrupts and return the previous PRIMASK, for a short critical section. */
static inline uint32_t cpu_irq_save(void)
{
    uint32_t primask;
    __asm volatile ("mrs %0, primask\n\tcpsid i" : "=r"(primask) :: "memory");
    return primask;
}

/* Restore PRIMASK as cpu_irq_save returned it. */
static inline void cpu_irq_restore(uint32_t primask)
{
    __asm volatile ("msr primask, %0" :: "r"(primask) : "memory");
}

#endif /* STM32F429_REGS_H */
