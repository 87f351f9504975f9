"""Host tests of the board's pure arithmetic (firmware_stm32/board/board_calc.h) and its
configuration (board_config.h).

Both headers are register-free by design, so they compile with the host gcc: they are built
into a cffi extension with the project's strict warning set and UBSan, and every value is
checked against

* the numbers of docs/sources.md (section STM32F429: CMSIS stm32f429xx.h, RM0090), copied here as
  independent constants;
* RM0090's formulas, re-derived in Python with exact fractions;
* the I2C-bus specification's minimum SCL high/low times (NXP UM10204, table 10).
"""

import math
import re
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest

cffi = pytest.importorskip("cffi")

BOARD_DIR = Path(__file__).resolve().parents[2] / "firmware_stm32" / "board"
CALC_H = BOARD_DIR / "board_calc.h"
CONFIG_H = BOARD_DIR / "board_config.h"

STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wshadow", "-Wconversion", "-Werror"]
UBSAN_FLAGS = ["-fsanitize=undefined", "-fno-sanitize-recover", "-fno-wrapv"]

INVALID = 0xFFFFFFFF

# Independent copies of docs/sources.md "STM32F429" (CMSIS stm32f429xx.h, RM0090), not read from the headers.
HSE = 8_000_000
HSI = 16_000_000
SYSCLK = 180_000_000
PCLK1 = 45_000_000
PCLK2 = 90_000_000
TIM_APB1 = 90_000_000
TIM_APB2 = 180_000_000
PLLCFGR_ST_EXAMPLE_Q7 = 0x07405A08  # M 8, N 360, P 2, Q 7, source HSE
LSI = 32_000
LSI_MIN, LSI_MAX = 17_000, 47_000   # STM32F429 datasheet, LSI oscillator characteristics
NEUTRAL_US = 1500
U_CL, U_CR = Fraction(-655, 10), Fraction(325, 10)   # paper's saturation, us


# --------------------------------------------------------------------------------------------
# Build
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def calc():
    """(ffi, lib) of board_config.h + board_calc.h built with the strict flags and UBSan (the cffi
    declarations cut from the two headers: host.cbuild.build_c)."""
    from host.cbuild import build_c

    mod = build_c("board_calc_test", [CONFIG_H, CALC_H], [], STRICT_FLAGS + UBSAN_FLAGS,
                  link_flags=["-fsanitize=undefined"])
    return mod.ffi, mod.lib


def pll(calc, src, vco_in, sysclk, p, q):
    ffi, lib = calc
    out = ffi.new("board_pll_t *")
    rc = lib.board_calc_pll(src, vco_in, sysclk, p, q, out)
    return rc, out


def clock_tree(calc, sysclk, ahb, apb1, apb2):
    ffi, lib = calc
    out = ffi.new("board_clocks_t *")
    rc = lib.board_calc_clock_tree(sysclk, ahb, apb1, apb2, out)
    return rc, out


def ceil_div(a, b):
    return -(-a // b)


# --------------------------------------------------------------------------------------------
# The headers stay host-compilable: no registers, nothing but <stdint.h>
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("header", [CALC_H, CONFIG_H], ids=lambda p: p.name)
def test_header_includes_no_registers(header):
    includes = re.findall(r'^\s*#\s*include\s*[<"]([^>"]+)[>"]', header.read_text(), re.M)
    # abc_app_config.h: the generated settings (plain numbers), only in the application build
    assert set(includes) <= {"stdint.h", "abc_app_config.h"}, f"{header.name} includes {includes}"
    assert "MMIO" not in header.read_text()


def test_headers_are_pedantic_c99(tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no host C compiler")
    src = tmp_path / "t.c"
    src.write_text('#include "board_config.h"\n#include "board_calc.h"\nint board_t_dummy;\n')
    res = subprocess.run(
        [cc, "-fsyntax-only", "-std=c99", "-pedantic-errors", *STRICT_FLAGS, "-I", str(BOARD_DIR),
         str(src)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("define, why", [
    ("-DBOARD_PWM_MIN_US=1600u", "PWM_MIN"),
    ("-DBOARD_PWM_MAX_US=1400u", "PWM_MIN"),
    ("-DBOARD_PWM_FRAME_HZ=1000u", "frame"),
    ("-DBOARD_UART_TX_BUF_SIZE=500u", "power of two"),
    ("-DBOARD_HSE_HZ=8500000u", "BOARD_HSE_HZ"),
    ("-DBOARD_MICROS_TIMER=3", "different timers"),
    ("-DBOARD_I2C_SPEED_HZ=1000000u", "BOARD_I2C_SPEED_HZ"),
])
def test_config_rejects_bad_settings(tmp_path, define, why):
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no host C compiler")
    src = tmp_path / "t.c"
    src.write_text('#include "board_config.h"\nint board_t_dummy;\n')
    res = subprocess.run([cc, "-fsyntax-only", define, "-I", str(BOARD_DIR), str(src)],
                         capture_output=True, text=True)
    assert res.returncode != 0
    assert why in res.stderr


# --------------------------------------------------------------------------------------------
# Configuration values
# --------------------------------------------------------------------------------------------
def test_config_matches_facts(calc):
    _, lib = calc
    assert lib.BOARD_HSE_HZ == HSE
    assert lib.BOARD_HSI_HZ == HSI
    assert lib.BOARD_SYSCLK_HZ == SYSCLK
    assert (lib.BOARD_AHB_DIV, lib.BOARD_APB1_DIV, lib.BOARD_APB2_DIV) == (1, 4, 2)
    assert lib.BOARD_LSI_HZ == LSI
    assert lib.BOARD_PWM_TICK_HZ == 1_000_000
    assert lib.BOARD_PWM_FRAME_HZ in (50, 400)
    assert lib.BOARD_PWM_NEUTRAL_US == NEUTRAL_US
    assert lib.BOARD_UART_BAUD == 9600
    assert lib.BOARD_I2C_SPEED_HZ in (100_000, 400_000)
    assert 250 <= lib.BOARD_IWDG_TIMEOUT_MS <= 1000


def test_pwm_band_is_widest_integer_band_inside_saturation(calc):
    _, lib = calc
    lo, hi = NEUTRAL_US + U_CL, NEUTRAL_US + U_CR          # 1434.5, 1532.5
    assert (lo, hi) == (Fraction(28690, 20), Fraction(30650, 20))
    assert lib.BOARD_PWM_MIN_US == math.ceil(lo) == 1435
    assert lib.BOARD_PWM_MAX_US == math.floor(hi) == 1532
    assert lo <= lib.BOARD_PWM_MIN_US < lo + 1
    assert hi - 1 < lib.BOARD_PWM_MAX_US <= hi


def test_pins_are_valid_alternate_functions(calc):
    """The configured pins are real AF mappings (STM32F429 datasheet DS9405, table 12)."""
    _, lib = calc
    port = "ABCDEFGHIJK"
    tim_ch = {  # (timer, channel) -> {(port, pin): af}
        (3, 1): {("A", 6): 2, ("B", 4): 2, ("C", 6): 2},
        (3, 2): {("A", 7): 2, ("B", 5): 2, ("C", 7): 2},
        (3, 3): {("B", 0): 2, ("C", 8): 2},
        (3, 4): {("B", 1): 2, ("C", 9): 2},
        (4, 1): {("B", 6): 2, ("D", 12): 2},
        (2, 1): {("A", 0): 1, ("A", 5): 1, ("A", 15): 1},
    }
    key = (lib.BOARD_PWM_TIMER, lib.BOARD_PWM_CHANNEL)
    assert key in tim_ch, f"test table lacks TIM{key[0]}_CH{key[1]}"
    pin = (port[lib.BOARD_PWM_PORT], lib.BOARD_PWM_PIN)
    assert tim_ch[key].get(pin) == lib.BOARD_PWM_AF

    i2c = {1: ({("B", 6), ("B", 8)}, {("B", 7), ("B", 9)}, 4)}
    scl_ok, sda_ok, af = i2c[lib.BOARD_I2C_INSTANCE]
    assert (port[lib.BOARD_I2C_SCL_PORT], lib.BOARD_I2C_SCL_PIN) in scl_ok
    assert (port[lib.BOARD_I2C_SDA_PORT], lib.BOARD_I2C_SDA_PIN) in sda_ok
    assert lib.BOARD_I2C_AF == af

    usart = {1: ({("A", 9), ("B", 6)}, {("A", 10), ("B", 7)}, 7),
             2: ({("A", 2), ("D", 5)}, {("A", 3), ("D", 6)}, 7),
             6: ({("C", 6), ("G", 14)}, {("C", 7), ("G", 9)}, 8)}
    tx_ok, rx_ok, af = usart[lib.BOARD_UART_USART]
    assert (port[lib.BOARD_UART_TX_PORT], lib.BOARD_UART_TX_PIN) in tx_ok
    assert (port[lib.BOARD_UART_RX_PORT], lib.BOARD_UART_RX_PIN) in rx_ok
    assert lib.BOARD_UART_AF == af

    used = [(lib.BOARD_PWM_PORT, lib.BOARD_PWM_PIN), (lib.BOARD_I2C_SCL_PORT, lib.BOARD_I2C_SCL_PIN),
            (lib.BOARD_I2C_SDA_PORT, lib.BOARD_I2C_SDA_PIN), (lib.BOARD_UART_TX_PORT, lib.BOARD_UART_TX_PIN),
            (lib.BOARD_UART_RX_PORT, lib.BOARD_UART_RX_PIN)]
    assert len(set(used)) == len(used), "two functions on one pin"
    # PA13/PA14 (SWD) and PB3 (SWO) stay free for the debugger.
    assert not {(0, 13), (0, 14), (1, 3)} & set(used)


# --------------------------------------------------------------------------------------------
# Clock tree, PLL, flash
# --------------------------------------------------------------------------------------------
def test_clock_tree_matches_facts(calc):
    rc, t = clock_tree(calc, SYSCLK, 1, 4, 2)
    assert rc == 0
    assert (t.sysclk_hz, t.hclk_hz, t.pclk1_hz, t.pclk2_hz) == (SYSCLK, SYSCLK, PCLK1, PCLK2)
    assert (t.tim_apb1_hz, t.tim_apb2_hz) == (TIM_APB1, TIM_APB2)


def test_clock_tree_fallback_hsi(calc):
    rc, t = clock_tree(calc, HSI, 1, 1, 1)
    assert rc == 0
    assert (t.hclk_hz, t.pclk1_hz, t.pclk2_hz, t.tim_apb1_hz, t.tim_apb2_hz) == (HSI,) * 5


@pytest.mark.parametrize("sysclk, ahb, apb1, apb2", [
    (SYSCLK, 1, 2, 2),      # PCLK1 90 MHz > 45
    (SYSCLK, 1, 4, 1),      # PCLK2 180 MHz > 90
    (SYSCLK, 3, 4, 2),      # no AHB /3
    (SYSCLK, 32, 4, 2),     # no AHB /32
    (SYSCLK, 1, 32, 2),     # no APB /32
    (200_000_000, 1, 8, 4),  # HCLK > 180 MHz
])
def test_clock_tree_rejects(calc, sysclk, ahb, apb1, apb2):
    assert clock_tree(calc, sysclk, ahb, apb1, apb2)[0] == -1


def test_prescaler_encodings(calc):
    _, lib = calc
    # RM0090 RCC_CFGR: HPRE 0xxx = /1, 1000 = /2 .. 1111 = /512 (no /32); PPRE 0xx = /1, 100 = /2 ..
    hpre = {1: 0x0, 2: 0x8, 4: 0x9, 8: 0xA, 16: 0xB, 64: 0xC, 128: 0xD, 256: 0xE, 512: 0xF}
    ppre = {1: 0x0, 2: 0x4, 4: 0x5, 8: 0x6, 16: 0x7}
    for d in range(0, 1030):
        assert lib.board_calc_hpre_bits(d) == hpre.get(d, INVALID)
        assert lib.board_calc_ppre_bits(d) == ppre.get(d, INVALID)
    assert lib.board_calc_ppre_bits(4) == 0b101 and lib.board_calc_ppre_bits(2) == 0b100


def test_timer_clock_doubling(calc):
    _, lib = calc
    assert lib.board_calc_apb_timer_hz(PCLK1, 4) == TIM_APB1
    assert lib.board_calc_apb_timer_hz(PCLK2, 2) == TIM_APB2
    assert lib.board_calc_apb_timer_hz(HSI, 1) == HSI


def test_pll_facts_register_value(calc):
    """The published PLL (ST's STM32F429I-Discovery example: M 8, N 360, P 2, Q 7 from HSE) encodes to 0x07405A08."""
    _, lib = calc
    rc, p = pll(calc, HSE, 1_000_000, SYSCLK, 2, 7)
    assert rc == 0
    assert (p.pllm, p.plln, p.pllp, p.pllq) == (8, 360, 2, 7)
    assert lib.board_calc_pllcfgr(p, 1) == PLLCFGR_ST_EXAMPLE_Q7
    # Independent encoding from RM0090's field table.
    assert PLLCFGR_ST_EXAMPLE_Q7 == 8 | (360 << 6) | ((2 // 2 - 1) << 16) | (1 << 22) | (7 << 24)
    assert lib.board_calc_pll_sysclk_hz(HSE, p) == SYSCLK
    # Q 7 puts the 48 MHz domain at 51.4 MHz: above the <= 48 MHz RM0090 asks for SDIO/RNG.
    assert lib.board_calc_pll_48_hz(HSE, p) == 360_000_000 // 7 > 48_000_000


def test_pll_default_config(calc):
    """The configured PLL: the published M, N, P and source; Q derived to keep PLL48CLK <= 48 MHz."""
    _, lib = calc
    rc, p = pll(calc, lib.BOARD_HSE_HZ, lib.BOARD_PLL_VCO_IN_HZ, lib.BOARD_SYSCLK_HZ,
                lib.BOARD_PLLP, lib.BOARD_PLLQ)
    assert rc == 0
    assert (p.pllm, p.plln, p.pllp) == (8, 360, 2)
    assert p.pllq == 8
    value = lib.board_calc_pllcfgr(p, 1)
    assert value & ~(0xF << 24) == PLLCFGR_ST_EXAMPLE_Q7 & ~(0xF << 24)
    assert value == 0x08405A08
    assert lib.board_calc_pll_sysclk_hz(HSE, p) == SYSCLK
    assert lib.board_calc_pll_48_hz(HSE, p) == 45_000_000


@pytest.mark.parametrize("hse_mhz", range(4, 27))
def test_pllm_follows_hse(calc, hse_mhz):
    """PLLM derives from BOARD_HSE_HZ: VCO input 1 MHz, VCO 360 MHz, SYSCLK 180 MHz."""
    _, lib = calc
    rc, p = pll(calc, hse_mhz * 1_000_000, 1_000_000, SYSCLK, 2, 0)
    assert rc == 0
    assert (p.pllm, p.plln, p.pllp, p.pllq) == (hse_mhz, 360, 2, 8)
    assert lib.board_calc_pll_sysclk_hz(hse_mhz * 1_000_000, p) == SYSCLK


def test_pll_two_mhz_vco_input(calc):
    rc, p = pll(calc, HSE, 2_000_000, SYSCLK, 2, 0)
    assert rc == 0
    assert (p.pllm, p.plln, p.pllp, p.pllq) == (4, 180, 2, 8)


@pytest.mark.parametrize("src, vco_in, sysclk, p, q", [
    (HSE, 1_000_000, SYSCLK, 3, 0),          # P must be 2, 4, 6, 8
    (HSE, 1_000_000, 200_000_000, 2, 0),     # above 180 MHz
    (HSE, 3_000_000, SYSCLK, 2, 0),          # VCO input above 2.1 MHz
    (HSE, 500_000, SYSCLK, 2, 0),            # VCO input below 0.95 MHz
    (8_500_000, 1_000_000, SYSCLK, 2, 0),    # HSE not a multiple of the VCO input
    (1_000_000, 1_000_000, SYSCLK, 2, 0),    # M = 1 < 2
    (HSE, 1_000_000, SYSCLK, 2, 1),          # Q = 1 < 2
    (HSE, 1_000_000, SYSCLK, 2, 16),         # Q = 16 > 15
    (HSE, 1_000_000, 24_000_000, 2, 0),      # VCO 48 MHz < 100 MHz
    (HSE, 1_000_000, SYSCLK, 8, 0),          # VCO 1440 MHz > 432 MHz
])
def test_pll_rejects(calc, src, vco_in, sysclk, p, q):
    assert pll(calc, src, vco_in, sysclk, p, q)[0] == -1


def test_flash_wait_states(calc):
    """RM0090 table 12 (2.7..3.6 V): 0 WS up to 30 MHz, one more per 30 MHz; 5 WS at 180 MHz."""
    _, lib = calc
    bands = [(0, 30), (30, 60), (60, 90), (90, 120), (120, 150), (150, 180)]
    for ws, (lo, hi) in enumerate(bands):
        assert lib.board_calc_flash_ws(lo * 1_000_000 + 1) == ws
        assert lib.board_calc_flash_ws(hi * 1_000_000) == ws
    assert lib.board_calc_flash_ws(SYSCLK) == 5
    assert lib.board_calc_flash_ws(HSI) == 0


# --------------------------------------------------------------------------------------------
# SysTick, timers, PWM
# --------------------------------------------------------------------------------------------
def test_systick_reload(calc):
    _, lib = calc
    assert lib.board_calc_systick_reload(SYSCLK, 1000) == 179_999
    assert lib.board_calc_systick_reload(HSI, 1000) == 15_999
    assert lib.board_calc_systick_reload(SYSCLK, 10) == INVALID        # 18e6 > 2^24
    assert lib.board_calc_systick_reload(SYSCLK, 7) == INVALID         # not exact
    assert lib.board_calc_systick_reload(SYSCLK, 0) == INVALID


def test_pwm_timer_matches_facts(calc):
    _, lib = calc
    assert lib.board_calc_tim_psc(TIM_APB1, 1_000_000) == 89
    assert lib.board_calc_tim_arr(1_000_000, 50) == 19_999
    assert lib.board_calc_tim_arr(1_000_000, 400) == 2_499
    assert lib.board_calc_tim_psc(HSI, 1_000_000) == 15                 # fallback keeps 1 us
    # Frame length: (PSC + 1) (ARR + 1) / f_TIM exactly 20 ms and 2.5 ms.
    assert Fraction(90 * 20_000, TIM_APB1) == Fraction(1, 50)
    assert Fraction(90 * 2_500, TIM_APB1) == Fraction(1, 400)


HSI_FAST = Fraction(45, 1000)   # DS9405 HSI accuracy, -40..105 C: at most +4.5 % (docs/sources.md)


def test_micros_divider_on_hsi_never_counts_fast(calc):
    """On HSI the time base's divider is rounded up: a count lasts >= 1 us even with the HSI 4.5 % fast."""
    _, lib = calc
    assert lib.BOARD_HSI_FAST_PPM == 45_000
    psc = lib.board_calc_tim_psc_slow(HSI, 1_000_000, lib.BOARD_HSI_FAST_PPM)
    assert psc == 16                                                    # 17 instead of 16
    assert Fraction(psc + 1, HSI * (1 + HSI_FAST)) * 10**6 >= 1          # 1.0167 us real at +4.5 %
    assert Fraction(psc, HSI * (1 + HSI_FAST)) * 10**6 < 1               # and no larger than needed
    # the MS5837 wait (9040 + 200 counts) then outlasts the 9.04 ms conversion; with 16 it did not
    assert (9040 + 200) * Fraction(psc + 1, HSI * (1 + HSI_FAST)) * 10**6 >= 9040
    assert (9040 + 200) * Fraction(16, HSI * (1 + HSI_FAST)) * 10**6 < 9040
    assert lib.board_calc_tim_psc_slow(TIM_APB1, 1_000_000, 0) == lib.board_calc_tim_psc(TIM_APB1, 1_000_000)
    assert lib.board_calc_tim_psc_slow(HSI, 3_000_000, 45_000) == INVALID   # not exact
    assert lib.board_calc_tim_psc_slow(HSI, 0, 45_000) == INVALID
    assert lib.board_calc_tim_psc_slow(HSI, 1, 45_000) == INVALID           # divider > 0x10000
    assert lib.board_calc_tim_psc_slow(HSI, 1_000_000, 0xFFFFFFFF) == INVALID   # overflow refused


def test_pwm_timer_rejects(calc):
    _, lib = calc
    assert lib.board_calc_tim_psc(TIM_APB1, 7_000_000) == INVALID       # not exact
    assert lib.board_calc_tim_psc(TIM_APB1, 1_000) == INVALID           # PSC > 0xFFFF
    assert lib.board_calc_tim_psc(TIM_APB1, 0) == INVALID
    assert lib.board_calc_tim_arr(1_000_000, 10) == INVALID             # ARR > 0xFFFF
    assert lib.board_calc_tim_arr(1_000_000, 0) == INVALID
    assert lib.board_calc_tim_arr(1_000_000, 300) == INVALID            # not exact


def test_configured_pwm_timer(calc):
    _, lib = calc
    rc, t = clock_tree(calc, lib.BOARD_SYSCLK_HZ, lib.BOARD_AHB_DIV, lib.BOARD_APB1_DIV,
                       lib.BOARD_APB2_DIV)
    assert rc == 0
    psc = lib.board_calc_tim_psc(t.tim_apb1_hz, lib.BOARD_PWM_TICK_HZ)
    arr = lib.board_calc_tim_arr(lib.BOARD_PWM_TICK_HZ, lib.BOARD_PWM_FRAME_HZ)
    assert psc == 89
    assert arr == {50: 19_999, 400: 2_499}[lib.BOARD_PWM_FRAME_HZ]
    assert lib.BOARD_PWM_MAX_US < arr + 1


def test_pwm_clamp_at_and_beyond_limits(calc):
    _, lib = calc
    lo, hi = lib.BOARD_PWM_MIN_US, lib.BOARD_PWM_MAX_US
    cases = {0: lo, 1000: lo, lo - 1: lo, lo: lo, lo + 1: lo + 1, 1500: 1500, hi - 1: hi - 1,
             hi: hi, hi + 1: hi, 2000: hi, 65535: hi}
    for us, want in cases.items():
        assert lib.board_calc_pwm_clamp_us(us, lo, hi) == want, us


def test_pwm_clamp_exhaustive(calc):
    _, lib = calc
    lo, hi = lib.BOARD_PWM_MIN_US, lib.BOARD_PWM_MAX_US
    clamp = lib.board_calc_pwm_clamp_us
    assert all(clamp(us, lo, hi) == min(max(us, lo), hi) for us in range(65536))


# --------------------------------------------------------------------------------------------
# USART
# --------------------------------------------------------------------------------------------
def test_usart_brr_matches_facts(calc):
    _, lib = calc
    assert lib.board_calc_usart_brr(PCLK2, 9600) == 0x249F
    assert lib.board_calc_usart_brr(PCLK1, 9600) == 0x1250
    assert lib.board_calc_usart_brr(HSI, 9600) == 1667


@pytest.mark.parametrize("pclk", [PCLK1, PCLK2, HSI])
@pytest.mark.parametrize("baud", [1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400,
                                  460800, 921600])
def test_usart_brr_rounds_to_nearest(calc, pclk, baud):
    """BRR = round(PCLK / baud) (OVER8 = 0: USARTDIV * 16); the baud error stays below 0.5/BRR."""
    _, lib = calc
    brr = lib.board_calc_usart_brr(pclk, baud)
    exact = Fraction(pclk, baud)
    want = math.floor(exact + Fraction(1, 2))
    if 16 <= want <= 0xFFFF and pclk // 16 >= baud:
        assert brr == want
        assert abs(Fraction(pclk, brr) - baud) / baud <= Fraction(1, 2 * brr)
    else:
        assert brr == INVALID


def test_usart_brr_rejects(calc):
    _, lib = calc
    assert lib.board_calc_usart_brr(PCLK2, 0) == INVALID
    assert lib.board_calc_usart_brr(PCLK2, 6_000_000) == INVALID       # > PCLK / 16
    assert lib.board_calc_usart_brr(PCLK2, 1000) == INVALID            # BRR > 0xFFFF


def test_configured_usart(calc):
    _, lib = calc
    rc, t = clock_tree(calc, lib.BOARD_SYSCLK_HZ, lib.BOARD_AHB_DIV, lib.BOARD_APB1_DIV,
                       lib.BOARD_APB2_DIV)
    pclk = t.pclk2_hz if lib.BOARD_UART_USART in (1, 6) else t.pclk1_hz
    brr = lib.board_calc_usart_brr(pclk, lib.BOARD_UART_BAUD)
    assert brr == {PCLK2: 0x249F, PCLK1: 0x1250}[pclk]
    assert abs(Fraction(pclk, brr) / lib.BOARD_UART_BAUD - 1) < Fraction(1, 1000)


# --------------------------------------------------------------------------------------------
# I2C
# --------------------------------------------------------------------------------------------
# I2C-bus specification (UM10204 rev. 7, table 10): minimum SCL low / high times, s.
T_LOW_MIN = {"sm": Fraction(47, 10**7), "fm": Fraction(13, 10**7)}
T_HIGH_MIN = {"sm": Fraction(4, 10**6), "fm": Fraction(6, 10**7)}


def i2c_timing(pclk1, ccr_reg):
    """(mode, Thigh, Tlow) of an I2C_CCR value by RM0090 section 27.6.8, in seconds."""
    ccr, fs, duty = ccr_reg & 0xFFF, (ccr_reg >> 15) & 1, (ccr_reg >> 14) & 1
    t = Fraction(1, pclk1)
    if not fs:
        return "sm", ccr * t, ccr * t
    if not duty:
        return "fm", ccr * t, 2 * ccr * t
    return "fm", 9 * ccr * t, 16 * ccr * t


def test_i2c_matches_facts(calc):
    _, lib = calc
    assert lib.board_calc_i2c_freq(PCLK1) == 45
    assert lib.board_calc_i2c_ccr(PCLK1, 100_000, 0) == 225
    assert lib.board_calc_i2c_trise(PCLK1, 100_000) == 46
    # docs/sources.md (STM32F429: I2C CCR and TRISE) "400 kHz fast mode, duty 2: CCR = 38":
    # duty 2 means Tlow/Thigh = 2, DUTY bit 0.
    assert lib.board_calc_i2c_ccr(PCLK1, 400_000, 0) == 0x8000 | 38
    assert lib.board_calc_i2c_trise(PCLK1, 400_000) == 14


def test_i2c_fast_duty_16_9(calc):
    """DUTY = 1 (Tlow/Thigh = 16/9): PCLK1 / (25 * 400 kHz) = 4.5, rounded up to 5 (360 kHz);
    4 would give 450 kHz, faster than the bus allows."""
    _, lib = calc
    reg = lib.board_calc_i2c_ccr(PCLK1, 400_000, 1)
    assert reg == 0x8000 | 0x4000 | 5
    assert Fraction(PCLK1, 25 * 400_000) == Fraction(9, 2)
    assert lib.board_calc_i2c_scl_hz(PCLK1, reg) == 360_000
    assert Fraction(PCLK1, 25 * 4) > 400_000


@pytest.mark.parametrize("pclk1", [2_000_000, 4_000_000, 8_000_000, 10_000_000, HSI,
                                   30_000_000, 42_000_000, PCLK1, 50_000_000])
@pytest.mark.parametrize("speed", [10_000, 50_000, 100_000, 200_000, 400_000])
@pytest.mark.parametrize("duty", [0, 1])
def test_i2c_ccr_is_fastest_within_spec(calc, pclk1, speed, duty):
    """CCR is the smallest value whose SCL is not faster than asked, and it meets UM10204's
    minimum high and low times; TRISE = floor(trise_max / Tpclk) + 1 from FREQ."""
    _, lib = calc
    reg = lib.board_calc_i2c_ccr(pclk1, speed, duty)
    if speed > 100_000 and pclk1 < 4_000_000:
        assert reg == INVALID
        return
    assert reg != INVALID
    mode, t_high, t_low = i2c_timing(pclk1, reg)
    assert mode == ("sm" if speed <= 100_000 else "fm")
    period = t_high + t_low
    assert 1 / period <= speed
    ccr = reg & 0xFFF
    if mode == "sm":
        assert ccr == max(4, ceil_div(pclk1, 2 * speed))
    else:
        mult = 25 if duty else 3
        assert ccr == max(1, ceil_div(pclk1, mult * speed))
        assert bool(reg & 0x4000) == bool(duty)
    if ccr > (4 if mode == "sm" else 1):
        assert 1 / (period * (ccr - 1) / ccr) > speed      # one less would be too fast
    assert t_high >= T_HIGH_MIN[mode]
    assert t_low >= T_LOW_MIN[mode]
    trise = lib.board_calc_i2c_trise(pclk1, speed)
    rise_ns = 1000 if mode == "sm" else 300
    assert trise == (pclk1 // 1_000_000) * rise_ns // 1000 + 1


def test_i2c_fallback_hsi(calc):
    _, lib = calc
    assert lib.board_calc_i2c_freq(HSI) == 16
    assert lib.board_calc_i2c_ccr(HSI, 100_000, 0) == 80
    assert lib.board_calc_i2c_trise(HSI, 100_000) == 17
    assert lib.board_calc_i2c_ccr(HSI, 400_000, 0) == 0x8000 | 14
    assert lib.board_calc_i2c_trise(HSI, 400_000) == 5


def test_i2c_rejects(calc):
    _, lib = calc
    assert lib.board_calc_i2c_freq(1_000_000) == INVALID
    assert lib.board_calc_i2c_freq(51_000_000) == INVALID
    assert lib.board_calc_i2c_ccr(PCLK1, 0, 0) == INVALID
    assert lib.board_calc_i2c_ccr(PCLK1, 1_000_000, 0) == INVALID
    assert lib.board_calc_i2c_ccr(3_000_000, 400_000, 0) == INVALID      # fast mode needs 4 MHz
    assert lib.board_calc_i2c_ccr(PCLK1, 1_000, 0) == INVALID            # CCR > 0xFFF
    assert lib.board_calc_i2c_trise(PCLK1, 0) == INVALID


def test_configured_i2c(calc):
    _, lib = calc
    rc, t = clock_tree(calc, lib.BOARD_SYSCLK_HZ, lib.BOARD_AHB_DIV, lib.BOARD_APB1_DIV,
                       lib.BOARD_APB2_DIV)
    reg = lib.board_calc_i2c_ccr(t.pclk1_hz, lib.BOARD_I2C_SPEED_HZ, lib.BOARD_I2C_FM_DUTY)
    trise = lib.board_calc_i2c_trise(t.pclk1_hz, lib.BOARD_I2C_SPEED_HZ)
    if lib.BOARD_I2C_SPEED_HZ == 100_000:
        assert (reg, trise) == (225, 46)
    else:
        assert (reg, trise) == (0x8000 | 38, 14)


# --------------------------------------------------------------------------------------------
# IWDG
# --------------------------------------------------------------------------------------------
def test_iwdg_formula_matches_facts(calc):
    """RM0090 section 21: timeout = 4 * 2^PR * (RLR + 1) / f_LSI; PR 3, RLR 999 at 32 kHz: 1 s."""
    _, lib = calc
    assert lib.board_calc_iwdg_timeout_ms(3, 999, LSI) == 1000
    assert lib.board_calc_iwdg_timeout_ms(0, 0xFFF, LSI) == 512         # reset values
    assert lib.board_calc_iwdg_timeout_ms(6, 0xFFF, LSI) == 32768       # longest
    assert lib.board_calc_iwdg_timeout_ms(7, 0, LSI) == 0
    assert lib.board_calc_iwdg_timeout_ms(0, 0x1000, LSI) == 0


def iwdg_ref(timeout_ms, lsi):
    ticks = math.floor(Fraction(timeout_ms * lsi, 1000) + Fraction(1, 2))
    for pr in range(7):
        div = 4 << pr
        reload = math.floor(Fraction(ticks, div) + Fraction(1, 2))
        if 1 <= reload <= 4096:
            return pr, reload - 1
    return None


def test_iwdg_choice(calc):
    ffi, lib = calc
    pr, rlr = ffi.new("uint32_t *"), ffi.new("uint32_t *")
    assert lib.board_calc_iwdg(1000, LSI, pr, rlr) == 0
    assert (pr[0], rlr[0]) == (1, 3999)          # finest resolution; same 1 s as PR 3 / RLR 999
    assert lib.board_calc_iwdg_timeout_ms(pr[0], rlr[0], LSI) == 1000
    assert lib.board_calc_iwdg(500, LSI, pr, rlr) == 0
    assert (pr[0], rlr[0]) == (0, 3999)
    for timeout in [1, 2, 10, 99, 250, 333, 500, 512, 513, 1000, 1234, 5000, 32768, 32769]:
        for lsi in [LSI_MIN, LSI, 40_000, LSI_MAX]:
            want = iwdg_ref(timeout, lsi)
            rc = lib.board_calc_iwdg(timeout, lsi, pr, rlr)
            if want is None:
                assert rc == -1, (timeout, lsi)
            else:
                assert rc == 0 and (pr[0], rlr[0]) == want, (timeout, lsi)
    assert lib.board_calc_iwdg(0, LSI, pr, rlr) == -1
    assert lib.board_calc_iwdg(1000, 0, pr, rlr) == -1
    assert lib.board_calc_iwdg(40_000, LSI, pr, rlr) == -1        # above 32.768 s


def test_configured_iwdg_over_lsi_range(calc):
    """The configured timeout: nominal as set, and inside 250..1000 ms at every LSI frequency
    the datasheet allows (17..47 kHz)."""
    ffi, lib = calc
    pr, rlr = ffi.new("uint32_t *"), ffi.new("uint32_t *")
    assert lib.board_calc_iwdg(lib.BOARD_IWDG_TIMEOUT_MS, lib.BOARD_LSI_HZ, pr, rlr) == 0
    ticks = (4 << pr[0]) * (rlr[0] + 1)
    assert Fraction(ticks * 1000, LSI) == lib.BOARD_IWDG_TIMEOUT_MS
    shortest = Fraction(ticks * 1000, LSI_MAX)
    longest = Fraction(ticks * 1000, LSI_MIN)
    assert 250 <= shortest and longest <= 1000, (float(shortest), float(longest))


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
