"""The flashed image boots on the virtual STM32F429: clock tree, pins, timers, watchdog, `board --check`."""
import json
import subprocess
import sys

import pytest

from codegen.profile import load_profile

RCC_CSR_PORRSTF, RCC_CSR_PINRSTF = 1 << 27, 1 << 26


@pytest.fixture(scope="module")
def booted(elf):
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf, water=lambda: (106325.0, 1500))
    fig = b.check()
    return b, fig


def test_check_figures_of_the_default_build(booted):
    from host.vboard.board import check_problems

    b, fig = booted
    assert fig["sysclk_hz"] == 180_000_000
    assert abs(fig["pwm_period_us"] - 20_000) <= 20 and fig["pwm_resolution_us"] == 1.0
    assert fig["pwm_pulse_us_at_boot"] == 1500.0
    assert abs(fig["uart_baud"] - 9600) <= 0.02 * 9600
    assert abs(fig["i2c_hz"] - 100_000) <= 5000
    assert fig["watchdog_timeout_ms"] == 500.0
    # a factory part (BOR_LEV = 11): this first boot also writes the option bytes once (BOR level 3,
    # test_review4.py), a stall of the model's option-write time; the boot itself stays below 20 ms
    opt_ms = sum(t1 - t0 for t0, t1, what in b.flash.busy if what == "option bytes") / 1e9
    assert opt_ms == b.flash.OPT_US / 1000
    assert 0 < fig["boot_ms"] - opt_ms < 20 and fig["first_sample_ms"] is not None and fig["first_sample_ms"] > fig["boot_ms"]
    assert check_problems(fig, load_profile(), b) == []


def test_clock_tree_flash_and_overdrive_from_the_registers(booted):
    b, _ = booted
    t = b.rcc.tree()
    assert (t["hclk_hz"], t["pclk1_hz"], t["pclk2_hz"], t["tim_apb1_hz"]) == (180e6, 45e6, 90e6, 90e6)
    assert b.flash.acr & 0xF == 5                              # 5 wait states at 180 MHz (RM0090 table 11)
    assert b.pwr.csr & (1 << 16) and b.pwr.csr & (1 << 17)     # ODRDY, ODSWRDY
    assert b.m.hclk == 180_000_000                              # the core's time base follows HCLK
    assert b.scs.fpu_enabled() and b.scs.vtor == 0x08000000
    assert b.tim[5].cr1 & 1 and b.tim[5].psc == 89              # the 1 MHz microsecond counter
    flags = b.board_diag()["reset_flags"]
    assert flags == RCC_CSR_PORRSTF | RCC_CSR_PINRSTF          # what the image found in RCC_CSR at power-on
    assert b.board_diag()["clock_status"] == 0 and b.board_diag()["init_errors"] == 0


def test_pins_match_board_config(booted):
    b, _ = booted
    pins = b.pins()
    assert {k: v["pin"] for k, v in pins.items()} == {"PWM": "PA6", "I2C_SCL": "PB8", "I2C_SDA": "PB9",
                                                      "UART_TX": "PA9", "UART_RX": "PA10"}
    for name, p in pins.items():
        assert p["got"] == p["want"], name
    assert pins["I2C_SCL"]["got"] == (2, 1, 4) and pins["PWM"]["got"] == (2, 0, 2)


def test_exceptions_run_and_sleep_skips_time(booted):
    b, _ = booted
    b.run_us(b.t_us + 200_000)
    assert b.m.exceptions_taken > 150                       # SysTick at 1 kHz (and USART1)
    assert b.image.sym("s_millis") and b.m.read_u32(b.image.sym("s_millis")) >= 190
    # WFI: far fewer instructions than cycles of a 180 MHz core
    assert b.m.instructions < 0.1 * b.m.cycles


def test_an_access_no_model_covers_stops_the_run(elf):
    from host.vboard.board import VirtualBoard
    from host.vboard.core import Stop

    b = VirtualBoard(elf, omit=("i2c1",))
    with pytest.raises(Stop) as e:
        b.run_us(50_000)
    s = e.value
    assert "unmapped" in s.kind and "0x400054" in s.detail
    assert s.where.split("+")[0] in ("peripheral_setup", "bus_recover", "board_i2c_init")
    assert 0x08000000 <= s.pc < 0x08100000


@pytest.mark.parametrize("name,figures", [("pll", ["sysclk_hz"]), ("brr", ["uart_baud"]),
                                          ("psc", ["pwm_resolution_us", "pwm_pulse_us_at_boot"])])
def test_broken_builds_are_caught(images, name, figures):
    r = subprocess.run([sys.executable, "-m", "host.cli", "board", "--elf", str(images[name]), "--check", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 1, r.stdout + r.stderr
    fig = json.loads(r.stdout)   # --json: stdout is the one document; the figures outside go to stderr (issue 25)
    bad = [ln.removeprefix("board: ").split(":")[0] for ln in r.stderr.splitlines()
           if ln.startswith("board: ") and not ln.startswith("board: note:")]
    assert bad == figures, r.stderr
    if name == "pll":
        assert fig["sysclk_hz"] == 168_000_000 and fig["pwm_resolution_us"] == 1.0   # the rest stays consistent
    if name == "brr":
        assert abs(fig["uart_baud"] - 57600) < 100
    if name == "psc":
        assert fig["pwm_resolution_us"] == 2.0 and fig["pwm_pulse_us_at_boot"] == 3000.0


def test_default_build_passes_check_on_the_cli(elf):
    r = subprocess.run([sys.executable, "-m", "host.cli", "board", "--elf", str(elf), "--check", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert set(json.loads(r.stdout)) == {"boot_ms", "sysclk_hz", "pwm_period_us", "pwm_resolution_us",
                                         "pwm_pulse_us_at_boot", "uart_baud", "i2c_hz", "watchdog_timeout_ms",
                                         "first_sample_ms"}


def test_missing_image_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "host.cli", "sim", "--controller", "elf", "--elf",
                        str(tmp_path / "none.elf")], capture_output=True, text=True)
    assert r.returncode == 2 and "run make firmware" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_no_peripheral_is_touched_with_its_clock_off_but_the_documented_pwr_reset(booted):
    """The I2C bus recovery used to write GPIOB's BSRR before GPIOB's clock was on (the write is
    lost, RM0090 §6.3.10). The one clock-off access left is clock.c's documented over-drive reset,
    which runs before PWREN on the first call after reset and is harmless there."""
    b, _ = booted
    off = [n for n in b.notes() if "clock off" in n]
    assert all(n.startswith("PWR ") for n in off), off
