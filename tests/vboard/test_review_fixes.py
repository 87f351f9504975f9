"""The board-layer review (issue 17) on the virtual board: each finding the models can show, shown fixed.

HSI fallback (no control, ESC line low), the clock security system (HSE failure -> CSSF, NMI, HSI,
ESC low, reset), the time base on a fast HSI (no early ADC read), a debugger halt (TIM3 and the
watchdog frozen), a stack overflow (MPU guard -> MemManage -> neutral, reset, reported), the
hardware-watchdog option with no crystal (no reset loop), the I2C 2-byte read at 16 MHz and 180 MHz
(no I2C_CR1 write while STOP is pending), and the ESC pin low from reset.
"""
import pytest

from codegen.profile import load_profile
from host.plant import load_plant

MODE_CONTROL = 1
APP_FAULT_SENSOR_READING, APP_FAULT_HAL = 1 << 2, 1 << 5
BOARD_INIT_ERR_CLOCK = 1 << 6
FAULT_STACK, FAULT_CSS = 1, 3
PA6 = 6
DEADZONE_HI_US = 7.0          # the profile's dead zone ends 7 µs above neutral
PS_PER_US = 10**6


def _loop(elf, **board_args):
    from host.vboard.loop import ElfLoop

    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf, board_args=board_args)
    lp.run_until_us(1000)
    lp.set_setpoint(0.8)          # off the start depth: the controller asks for thrust
    return lp


def _pa6_low_output(board):
    ga = board.gpio[0]
    return ga.mode(PA6) == 1 and ga.level(PA6) == 0


def _texts(data):
    from host.vboard.loop import parse_mavlink

    return [m for m in parse_mavlink(bytes(data))]


@pytest.mark.parametrize("hsi_error", [-0.01, +0.045])
def test_hsi_fallback_does_not_control(elf, hsi_error):
    """No crystal: the board runs on an HSI that is off by hsi_error; the ESC line stays low (no pulses),
    every thrust request is held and counted, the fault is in the flags and the app's fault_flags, the
    telemetry still runs, and the MS5837 is never read early (the time base counts slow on HSI)."""
    hsi = int(16_000_000 * (1 + hsi_error))
    lp = _loop(elf, hse_ok=False, hsi_hz=hsi)
    lp.run_until_us(5_000_000)
    b = lp.board
    d = b.board_diag()
    assert d["clock_status"] == -2 and d["init_errors"] & BOARD_INIT_ERR_CLOCK
    # what the timer would make of neutral on this HSI: 1500 counts of (PSC + 1) / f_TIM
    tim3 = lp.tim3
    pulse_us = 1500 * (tim3.psc_a + 1) * 1e6 / tim3.f
    assert abs(pulse_us - 1500 / (1 + hsi_error)) < 0.01
    if hsi_error < 0:
        assert pulse_us - 1500 > DEADZONE_HI_US          # 1515 µs: past the dead zone -> thrust
    # ... which is why the pin never gets the timer: no pulses at all, the line driven low
    assert all(o is None for _, o in tim3.trace)
    assert _pa6_low_output(b) and d["pwm_us"] == 0
    assert d["pwm_held"] > 0                              # the app asked for thrust; none was output
    assert lp.field("fault_flags") & APP_FAULT_HAL
    # telemetry on HSI: frames parse, the HAL fault is in the state the ground station gets
    msgs = _texts(b.usart.tx_bytes)
    assert any(m.get_type() == "HEARTBEAT" for m in msgs)
    assert [m.text for m in msgs if m.get_type() == "STATUSTEXT"].count(
        "ABC: on the backup clock (HSI): thruster held") == 1             # told once, by name
    # a count of the time base lasts at least 1 µs of real time even with the HSI 4.5 % fast, so the
    # driver's wait of 9040 + 200 counts is never shorter than the conversion's 9.04 ms maximum
    tim5 = b.tim[5]
    count_us = (tim5.psc_a + 1) * 1e6 / tim5.f
    assert count_us >= 1.0 and (9040 + 200) * count_us >= 9040
    assert b.sensor.early_reads == 0 and b.sample_count() > 50
    assert not lp.field("fault_flags") & APP_FAULT_SENSOR_READING


def test_css_hse_failure_to_neutral_and_reset(elf):
    """The crystal stops while controlling: CSS -> NMI -> ESC line low within microseconds, reset, the
    next boot on HSI with the ESC held, the CSS cause reported."""
    lp = _loop(elf)
    lp.run_until_us(4_500_000)
    assert lp.field("mode") == MODE_CONTROL and lp.pwm_now() != 1500.0
    b = lp.board
    t_fail = 4_600_000
    b.fail_hse_at_us(t_fail)
    lp.run_until_us(t_fail + 20_000)
    (t_css, _), = b.rcc.css_events
    after = [(t, o) for t, o in lp.tim3.trace if t >= t_fail * PS_PER_US]
    # at the switch TIM3 counts at 8 MHz (HSI / 4 x 2: the timer follows its clock), then the NMI takes the
    # pin: pulses stop, the ESC line goes low
    low = [k for k, (t, o) in enumerate(after) if o is None]
    assert low and all(o[0] > 100_000 for _, o in after[:low[0]]), after[:3]
    t_low_us = (after[low[0]][0] - t_css) / PS_PER_US
    assert t_low_us < 20.0, t_low_us                      # NMI entry + a few register writes on HSI
    (t_reset, cause), = b.m.reset_log
    assert cause == "software" and (t_reset - t_css) / PS_PER_US < 100.0
    lp.run_until_us(t_fail + 5_000_000)
    d = b.board_diag()
    assert d["fault_cause"] == FAULT_CSS and d["fault_resets"] == 1
    assert d["clock_status"] == -2 and d["init_errors"] & BOARD_INIT_ERR_CLOCK
    t_low = after[low[0]][0]
    assert all(o is None for t, o in lp.tim3.trace if t >= t_low)     # never a pulse again on HSI
    assert _pa6_low_output(b) and lp.field("fault_flags") & APP_FAULT_HAL
    test_css_hse_failure_to_neutral_and_reset.measured = (t_low_us, (t_reset - t_css) / PS_PER_US)


def test_debug_halt_freezes_the_pulse_and_the_watchdog(elf):
    """A debugger halts the core for 2 s (longer than any watchdog timeout): TIM3 stops with it (no
    pulses while halted), the watchdog does not fire, and control goes on afterwards."""
    lp = _loop(elf)
    lp.run_until_us(4_500_000)
    b = lp.board
    assert b.dbgmcu.regs[0x8] & (1 << 1) and b.dbgmcu.regs[0x8] & (1 << 12)   # DBG_TIM3_STOP, DBG_IWDG_STOP
    assert lp.tim3.output() is not None
    t0 = b.m.now_ps()
    b.debug_halt(2_000_000)
    t1 = b.m.now_ps()
    during = [o for t, o in lp.tim3.trace if t0 <= t < t1]
    assert during and all(o is None for o in during)
    assert b.m.reset_log == [] and b.iwdg.expiries == 0
    lp.run_until_us(b.t_us + 500_000)
    assert lp.tim3.output() is not None and lp.field("mode") == MODE_CONTROL


# runaway recursion put into free SRAM: push {r0-r7}; b.n back to the push
RECURSE_ADDR = 0x2002FF20
RECURSE = bytes.fromhex("ffb4" "fde7")


def test_stack_overflow_hits_the_guard(elf):
    """The stack runs away: the MPU guard faults (MemManage, stacking error), the handler on a fresh
    stack puts the ESC at neutral and resets; the next boot reports the stack fault and controls again."""
    lp = _loop(elf)
    lp.run_until_us(4_500_000)
    b = lp.board
    guard = b.image.sym("__stack_guard_start__")
    assert b.scs.no_access_regions() == [(guard, guard + 256)]
    b.m.uc.mem_write(RECURSE_ADDR, RECURSE)
    t_inj = b.m.now_ps()
    b.m.uc.reg_write(b.m.A.UC_ARM_REG_PC, RECURSE_ADDR | 1)
    lp.run_until_us(b.t_us + 50_000)
    (t_hit, addr, _pc), = b.scs.mpu_faults
    assert guard <= addr < guard + 256
    (t_reset, cause), = b.m.reset_log
    assert cause == "software"
    trip_us, reset_us = (t_hit - t_inj) / PS_PER_US, (t_reset - t_hit) / PS_PER_US
    # handler: neutral, the pulse in progress ends (board_pwm_quiet: at most 1.6 ms), record, SYSRESETREQ
    assert reset_us < 1620.0, reset_us
    # between the fault and the reset the pulse was set to neutral; after it, no pulses, then neutral
    assert all(o is None or o[1] == 1500.0 for t, o in lp.tim3.trace if t >= t_reset)
    lp.run_until_us(b.t_us + 4_500_000)
    d = b.board_diag()
    assert d["fault_cause"] == FAULT_STACK and d["fault_resets"] == 1
    assert d["fault_cfsr"] & 0x82 == 0x82                 # DACCVIOL with MMFAR valid
    assert lp.field("mode") == MODE_CONTROL
    test_stack_overflow_hits_the_guard.measured = (trip_us, reset_us)


def test_hardware_watchdog_option_without_crystal_no_reset_loop(elf):
    """WDG_SW = 0 (IWDG on from reset, 348 ms at a 47 kHz LSI) and no crystal: the HSE wait is longer
    than the watchdog, yet the clock waits reload it, so the board boots (on HSI) and stays up."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf, hse_ok=False, hw_watchdog=True, lsi_hz=47_000)
    assert b.iwdg.running and b.iwdg.timeout_ps() / 1e9 < 350.0
    b.run_us(3_000_000)
    assert b.t_main is not None and b.m.reset_log == [] and b.iwdg.expiries == 0
    boot_ms = b.t_main / 1e9
    assert boot_ms > b.iwdg.timeout_ps() / 1e9            # the HSE time-out alone outlasts the reset timeout
    assert b.board_diag()["clock_status"] == -2
    test_hardware_watchdog_option_without_crystal_no_reset_loop.measured = boot_ms


@pytest.mark.parametrize("hse_ok", [True, False])
def test_i2c_no_cr1_write_while_stop_pending(elf, hse_ok):
    """PROM (2-byte) and ADC (3-byte) reads at 180 MHz and on HSI 16 MHz: no CR1 write while STOP waits."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf, hse_ok=hse_ok)
    b.run_us(300_000 if hse_ok else 1_500_000)             # on HSI after the HSE time-out
    assert b.sample_count() > 0
    assert b.rcc.tree()["hclk_hz"] == (180_000_000 if hse_ok else 16_000_000)
    assert not [n for n in b.notes() if "STOP is pending" in n]


def test_esc_pin_low_from_reset(elf):
    """PA6 is an output driven low (pull-down on) a few µs after reset, long before the PWM starts."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    b.run_us(5)
    ga = b.gpio[0]
    assert _pa6_low_output(b) and ga.pupd(PA6) == 2
    b.run_us(1000)                                        # clock bring-up: still low, no pulses
    assert _pa6_low_output(b) and b.tim[3].output() is None
    b.run_us(100_000)
    assert b.tim[3].output() is not None and b.tim[3].output()[1] == 1500.0
