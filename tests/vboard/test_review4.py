"""Issue 24, the remaining board items on the virtual board: the brown-out level (item 8), the crystal
frequency checked against HSI before the PLL starts (item 9) and the ESC line in a debug halt (item 4). Each
model change is shown on its own, then the image's behaviour that it makes visible.
"""
import struct

import pytest

from host.vboard.clock import FlashIface

PS_PER_MS = 10**9
OPTCR_FACTORY = 0x0FFFAAED     # RM0090 3.9.10: FLASH_OPTCR reset value (BOR_LEV = 11: off; OPTLOCK set)
BOR_LEV_MASK = 0xC             # FLASH_OPTCR bits 3:2; 00 = BOR level 3 (2.70-3.60 V)


def _boot(b, limit_ms=3000):
    """Run until the superloop's first app_step (or limit_ms of emulated time)."""
    t = b.t_us
    while b.t_main is None and b.t_us < t + limit_ms * 1000:
        b.run_us(b.t_us + 50_000)
    assert b.t_main is not None, "no superloop"


# ---- item 8: brown-out reset level ---------------------------------------------------------------------

def test_flash_model_option_bytes_factory_value_and_lock(elf):
    """The model change: FLASH_OPTCR reads the factory value (BOR_LEV = 11, OPTLOCK set) before the image
    runs; a write while OPTLOCK is set is ignored and noted; the option bytes survive a reset."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    fl = b.flash
    assert fl.read(0x14, 4) == OPTCR_FACTORY and (fl.read(0x14, 4) >> 2) & 3 == 0b11
    fl.write(0x14, 4, OPTCR_FACTORY & ~BOR_LEV_MASK & ~1 | 2)
    assert fl.read(0x14, 4) == OPTCR_FACTORY and fl.opt_writes == []
    assert any("OPTLOCK" in n for n in fl.notes)
    fl.write(0x08, 4, FlashIface.OPTKEY1)
    fl.write(0x08, 4, FlashIface.OPTKEY2)
    assert fl.read(0x14, 4) & 1 == 0                            # unlocked
    fl.reset("pin")
    assert fl.read(0x14, 4) == OPTCR_FACTORY                    # locked again, nothing programmed
    b2 = VirtualBoard(elf, bor_lev=0)
    assert b2.flash.read(0x14, 4) == OPTCR_FACTORY & ~BOR_LEV_MASK


def test_first_boot_sets_bor_level_3_once(elf):
    """Factory option bytes (BOR_LEV = 11): the first boot programs BOR level 3 with one option-byte write
    that keeps every other bit (RDP 0xAA, nWRP, WDG_SW, nRST_*); the next boot (a software reset, the
    option bytes reloaded) finds it set and writes nothing; the OPTCR is locked again after the write.
    The old image never wrote the option bytes (BOR stayed off)."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    _boot(b)
    fl = b.flash
    assert len(fl.opt_writes) == 1, fl.opt_writes
    written = fl.opt_writes[0][1]
    assert written & BOR_LEV_MASK == 0                           # level 3
    assert written == OPTCR_FACTORY & ~BOR_LEV_MASK & ~0x3       # nothing else changed (OPTLOCK, OPTSTRT aside)
    assert fl.read(0x14, 4) & 1                                  # OPTLOCK set again
    assert b.board_diag()["init_errors"] == 0 and b.board_diag()["clock_status"] == 0
    assert not [n for n in fl.notes if "OPTCR" in n]
    b.m.request_reset("software")
    b.run_us(b.t_us + 10)
    _boot(b)
    assert len(b.m.reset_log) == 1 and len(fl.opt_writes) == 1
    assert fl.read(0x14, 4) == (OPTCR_FACTORY & ~BOR_LEV_MASK)


def test_bor_already_set_is_not_rewritten(elf):
    """Option bytes with BOR level 3 already (a board set at the bench): no option-byte write at all."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf, bor_lev=0)
    _boot(b)
    assert b.flash.opt_writes == [] and b.board_diag()["init_errors"] == 0


# ---- item 9: the crystal's frequency against HSI ---------------------------------------------------------

HSI_HZ = 16_000_000
HSE_CHECK_EDGES = 31 * 8       # clock.c: HSE_RTC = HSE / 31 (RTCPRE), captured every 8 edges
CLOCK_FALLBACK_HSE_FREQ = -8   # board.h BOARD_CLOCK_FALLBACK_HSE_FREQ
BOARD_INIT_ERR_CLOCK = 1 << 6


def test_tim11_model_captures_hse_rtc_at_the_crystal_frequency(elf):
    """The model change: the virtual board's crystal frequency (hse_hz) drives HSE_RTC, which TIM11 CH1
    captures; two successive captures the image read are HSI * 248 / HSE counts apart (8 MHz: 496; 12 MHz:
    331), the board otherwise set up as configured (8 MHz)."""
    from host.vboard.board import VirtualBoard

    for hse_hz in (8_000_000, 12_000_000):
        b = VirtualBoard(elf, hse_hz=hse_hz)
        b.run_us(30_000)
        caps = b.tim11.captures
        assert len(caps) == 2, caps
        want = HSI_HZ * HSE_CHECK_EDGES / hse_hz
        assert abs(((caps[1][1] - caps[0][1]) & 0xFFFF) - want) <= 1, (hse_hz, caps, want)
        assert (caps[1][0] - caps[0][0]) / 1e12 >= HSE_CHECK_EDGES / hse_hz   # read a capture period apart


RCC_CFGR, RCC_APB2ENR, TIM11 = 0x40023808, 0x40023844, 0x40014800


def test_tim11_captures_hse_rtc_only_with_ti1_rmp_10(elf):
    """The model change: TIM11_OR TI1_RMP = 10 connects HSE_RTC to TIM11_CH1; 00, 01 and 11 connect the GPIO
    pin (ST's HAL: TIM_TIM11_HSE = 0x2, TIM_TIM11_GPIO = 0), which the board does not drive. The old model took
    11 as HSE_RTC, so the image's crystal check, which wrote 11, passed there and would have captured nothing
    on the silicon: every boot on HSI, the thruster held. Set up by hand on a running board as clock.c does
    (RTCPRE 31, IC1 every 8 edges): captures with 10 only."""
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    b.run_us(30_000)
    b.poke(RCC_APB2ENR, b.peek(RCC_APB2ENR) | 1 << 18)
    b.poke(RCC_CFGR, (b.peek(RCC_CFGR) & ~(0x1F << 16)) | 31 << 16)
    per_us = HSE_CHECK_EDGES / 8.0                  # 8 MHz / 31, every 8th edge: 31 us
    got = {}
    for rmp in (0b00, 0b01, 0b11, 0b10):
        for off, v in ((0x00, 0), (0x20, 0), (0x10, 0), (0x50, rmp), (0x28, 0), (0x2C, 0xFFFF),
                       (0x18, 1 | 3 << 2), (0x20, 1), (0x00, 1)):
            b.poke(TIM11 + off, v)
        n0 = len(b.tim11.captures)
        t_end = b.t_us + 10 * per_us
        while b.t_us < t_end and not b.peek(TIM11 + 0x10) & 0x2:
            b.run_us(b.t_us + per_us / 4)
        got[rmp] = bool(b.peek(TIM11 + 0x10) & 0x2)
        if got[rmp]:
            b.peek(TIM11 + 0x34)                    # the capture, read as the image reads it (clears CC1IF)
            assert len(b.tim11.captures) == n0 + 1
    assert got == {0b00: False, 0b01: False, 0b11: False, 0b10: True}, got


def _run_with_crystal(elf, hse_hz):
    from host.vboard.loop import ElfLoop, parse_mavlink
    from host.plant import load_plant
    from codegen.profile import load_profile

    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf, board_args={"hse_hz": hse_hz})
    lp.run_until_us(1000)
    lp.set_setpoint(0.8)                        # the controller asks for thrust
    lp.run_until_us(3_000_000)
    texts = [m.text for m in parse_mavlink(bytes(lp.board.usart.tx_bytes)) if m.get_type() == "STATUSTEXT"]
    return lp, texts


def test_a_25_mhz_crystal_runs_on_hsi_and_says_so(elf):
    """A 25 MHz crystal fitted on the 8 MHz setting: the PLL would run from 6.25 MHz at PLLM 4 (VCO 1125
    MHz, SYSCLK 562.5 MHz). The image measures the crystal against HSI (159 counts, not 496), never starts
    the PLL, runs on HSI with the thruster held (no pulses on PA6) and reports it: clock_status -8, the
    init error, STATUSTEXT "on the backup clock". The old image ran the PLL from it (the model's notes)."""
    lp, texts = _run_with_crystal(elf, 25_000_000)
    b = lp.board
    d = b.board_diag()
    assert d["clock_status"] == CLOCK_FALLBACK_HSE_FREQ and d["init_errors"] & BOARD_INIT_ERR_CLOCK
    assert b.rcc.tree()["sysclk_hz"] == HSI_HZ and not b.rcc.regs[0] & (1 << 24)      # PLL off
    caps = b.tim11.captures
    assert abs(((caps[1][1] - caps[0][1]) & 0xFFFF) - HSI_HZ * HSE_CHECK_EDGES / 25_000_000) <= 1
    assert not [n for n in b.notes() if "PLL" in n or "above its maximum" in n], b.notes()
    assert all(o is None for _, o in b.tim[3].trace)                                    # no pulses
    assert texts.count("ABC: on the backup clock (HSI): thruster held") == 1


def test_the_8_mhz_crystal_runs_the_pll_as_before(elf):
    """The configured 8 MHz crystal: the check passes (496 counts) and the board runs at 180 MHz from the
    PLL, no fallback, no backup-clock message, pulses on PA6."""
    lp, texts = _run_with_crystal(elf, 8_000_000)
    b = lp.board
    d = b.board_diag()
    assert d["clock_status"] == 0 and d["init_errors"] == 0
    assert b.rcc.tree()["sysclk_hz"] == 180_000_000
    caps = b.tim11.captures
    assert ((caps[1][1] - caps[0][1]) & 0xFFFF) == HSI_HZ * HSE_CHECK_EDGES // 8_000_000
    assert any(o is not None for _, o in b.tim[3].trace)
    assert not [t for t in texts if "backup clock" in t]


# ---- item 4: a debug halt and the ESC line ---------------------------------------------------------------

HALTS = 300
TIM3_CCR1, DBGMCU_APB1_FZ = 0x40000434, 0xE0042008


def _halting_board(elf):
    from host.vboard.board import VirtualBoard

    b = VirtualBoard(elf)
    b.run_us(100_000)                       # booted, neutral pulses on PA6
    tim3 = b.tim[3]
    assert tim3.output() == (20_000.0, 1500.0) and b.dbgmcu.regs[0x8] & 0x2   # DBG_TIM3_STOP (pwm.c)
    return b, tim3


def test_tim_freeze_holds_the_line_level(elf):
    """The model change: with DBG_TIM3_STOP a halted core freezes TIM3 and its output keeps the level it had
    (RM0090 38.16.4): high for the whole halt when the halt came within a pulse, low otherwise; no edges
    meanwhile, and after the resume the pulse goes on from its count (it lasted its width plus the halt).
    300 halts at random phases: each held level is the one at the halt, about 7.5 % of them high (1500 of
    20,000 us at 50 Hz). The old model only said "no pulses", which cannot tell the two apart."""
    import random

    b, tim3 = _halting_board(elf)
    rng = random.Random(44)
    high = 0
    for _ in range(HALTS):
        b.run_us(b.t_us + rng.uniform(0.0, 20_000.0))
        in_pulse = tim3.cnt() < 1500
        n = len(tim3.trace)
        t0 = b.m.now_ps()
        b.debug_halt(rng.uniform(25_000.0, 60_000.0))
        t_from, t_to, level = tim3.held[-1]
        assert (t_from, t_to) == (t0, b.m.now_ps()) and level == int(in_pulse)
        assert [o for t, o in tim3.trace[n:] if t < t_to] == [None]             # no edges while halted
        high += level
    print(f"\n{HALTS} halts at random phases: {high} held the ESC line high ({100 * high / HALTS:.1f} %)")
    assert 0.03 * HALTS < high < 0.13 * HALTS
    assert tim3.cut_pulses == [] and b.m.reset_log == []


def test_esc_halt_script_ends_the_pulses_without_cutting_one(elf):
    """The debugger's handlers (firmware_stm32/debug/esc_halt.cfg) run by the virtual board's debugger at each
    halt and resume: at 300 random phases no halt holds the line for any time, the pulse in progress ends at
    its width (no pulse cut short), the frames after it have none (CCR1 0: signal loss for the ESC), and on
    resume CCR1 and DBG_TIM3_STOP are as before, the next frame's pulse the old width. Without the handlers
    the same phases hold the line high (the test above)."""
    import random

    from host.vboard.board import ESC_HALT_SCRIPT

    b, tim3 = _halting_board(elf)
    rng = random.Random(45)
    in_pulse = 0
    for _ in range(HALTS):
        b.run_us(b.t_us + rng.uniform(0.0, 20_000.0))
        tim3.sync()
        before = tim3.output()
        in_pulse += tim3.cnt() < before[1]
        ccr1 = b.peek(TIM3_CCR1)
        n, t0 = len(tim3.trace), b.m.now_ps()
        b.debug_halt(rng.uniform(25_000.0, 60_000.0), script=ESC_HALT_SCRIPT)
        t1 = b.m.now_ps()
        assert tim3.held[-1][0] == tim3.held[-1][1] == t0                # released at once
        assert b.peek(TIM3_CCR1) == ccr1 and b.peek(DBGMCU_APB1_FZ) & 0x2
        b.run_us(b.t_us + 20_000.0)                                     # the next update loads CCR1 again
        during = [o for t, o in tim3.trace[n:] if t0 < t < t1]
        assert during and during[-1] == (20_000.0, 0.0), during           # no pulses by the halt's end
        tim3.sync()
        assert tim3.output() == before
    print(f"\n{HALTS} halts with esc_halt.cfg, {in_pulse} inside a pulse: none held the line, "
          f"pulses cut short: {len(tim3.cut_pulses)}")
    assert in_pulse > 0.03 * HALTS
    assert tim3.cut_pulses == [] and b.m.reset_log == []


def test_esc_halt_script_after_the_poll_latency(elf):
    """OpenOCD sees a breakpoint's halt at its next poll: a halt within a pulse holds the line high until the
    handlers run (here 10 ms later), then the pulse goes on to its width (a longer pulse, never a shorter one)
    and no pulse follows."""
    from host.vboard.board import ESC_HALT_SCRIPT

    b, tim3 = _halting_board(elf)
    while not 200 < tim3.cnt() < 1000:
        b.run_us(b.t_us + 100.0)
    t0 = b.m.now_ps()
    b.debug_halt(50_000.0, script=ESC_HALT_SCRIPT, script_delay_us=10_000.0)
    t_from, t_to, level = tim3.held[-1]
    assert t_from == t0 and abs(t_to - (t0 + 10 * PS_PER_MS)) < PS_PER_MS // 1000 and level == 1
    b.run_us(b.t_us + 20_000.0)
    tim3.sync()
    assert tim3.cut_pulses == [] and tim3.output() == (20_000.0, 1500.0)


def test_debugger_script_refuses_what_it_does_not_know(tmp_path):
    """The virtual board's debugger reads only the script's subset of OpenOCD's Tcl: anything else is one line
    naming the file and line."""
    from host.vboard.debug_script import load
    from host.vboard.elf import VBoardError

    bad = tmp_path / "bad.cfg"
    bad.write_text("$_TARGETNAME configure -event halted {\n    mww 0x40000434 0\n    reset halt\n}\n")
    with pytest.raises(VBoardError, match=r"^bad.cfg:3: not understood by the virtual board's debugger: reset halt$"):
        load(bad)
    with pytest.raises(VBoardError, match="no such debugger script"):
        load(tmp_path / "missing.cfg")


# ---- item 5: the flash map (F_SIZE, DB1M) and the parameter log's sectors --------------------------------

# name: (flash_kb, db1m, the log's SNBs, its base, its sectors, in the code's bank)
MAPS = {"1M": (1024, False, (10, 11), 0x080C0000, (10, 11), True),
        "1M-DB1M": (1024, True, (22, 23), 0x080C0000, (18, 19), False),
        "2M": (2048, False, (26, 27), 0x081C0000, (22, 23), False)}
FAST_ERASE = {"program_us": 16.0, "erase_128k_us": 100_000.0}   # the tests' erase: 100 ms (DS9405: 1-2 s)


def test_flash_model_sector_maps():
    """The model change: the flash organisation of each part (RM0090 3.3 tables 5-7): SNB -> address, size and
    bank; bank 2's sectors 12-23 have SNB 16-27; the 512 KB part has no room for the log; other sizes are
    refused in one line."""
    from host.vboard.clock import FlashMap
    from host.vboard.elf import VBoardError

    for name, (kb, db1m, log, base, _, one_bank) in MAPS.items():
        fm = FlashMap(kb, db1m)
        assert fm.log == log and fm.param == (base, 256 * 1024) and fm.dual == (not one_bank), name
        assert [fm.sectors[s][2] for s in log] == [1 if one_bank else 2] * 2, name
        assert sum(size for _, size, _ in fm.sectors.values()) == kb * 1024, name
    assert FlashMap(1024, True).sectors[16] == (0x08080000, 16 * 1024, 2)   # sector 12: bank 2's first
    assert FlashMap(2048).sectors[16] == (0x08100000, 16 * 1024, 2) and 12 not in FlashMap(2048).sectors
    assert FlashMap(512).log is None and max(FlashMap(512).sectors) == 7
    with pytest.raises(VBoardError, match=r"^flash_kb: 512, 1024 or 2048"):
        FlashMap(1536)


def _full_sector_log(path):
    """Sector 0 full of good records, sector 1 not blank: the next PARAM_SET erases sector 1 first."""
    from host.vboard.clock import ParamFlash
    from tests.vboard.test_review3 import full_log

    full_log(path, 1)
    data = bytearray(path.read_bytes())
    data[ParamFlash.SECTOR:ParamFlash.SECTOR + 8] = b"\x00" * 8
    path.write_bytes(bytes(data))


def _param_session(elf, pfile, board_args, msgs, until_us):
    from pymavlink.dialects.v20 import common as m2
    from codegen.profile import load_profile
    from host.plant import load_plant
    from host.vboard.loop import ElfLoop, parse_mavlink

    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf, board_args={"param_file": pfile, **board_args})
    lp.boot()
    lp.run_until_us(4_000_000)
    gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    for msg in msgs:
        lp.board.usart.give(msg.pack(gcs))
    lp.run_until_us(until_us)
    assert lp.board.m.fault is None, lp.board.m.fault
    return lp, parse_mavlink(bytes(lp.board.usart.tx_bytes))


def test_the_image_reads_f_size_and_db1m(elf):
    """What the image finds: F_SIZE at 0x1FFF7A22 (KB) and FLASH_OPTCR.DB1M as each part has them."""
    from host.vboard.board import VirtualBoard

    for kb, db1m in ((1024, False), (1024, True), (2048, False), (512, False)):
        b = VirtualBoard(elf, flash_kb=kb, db1m=db1m)
        assert b.peek(0x1FFF7A20) >> 16 == kb
        assert bool(b.peek(0x40023C14) >> 30 & 1) == db1m
        b.run_us(30_000)
        assert b.t_main is not None and b.m.fault is None


@pytest.mark.parametrize("name", list(MAPS))
def test_the_log_rolls_over_into_the_maps_sectors(elf, tmp_path, name):
    """Each map: a PARAM_SET that needs a sector erase (sector 0 full, sector 1 not blank) erases the map's
    second log sector (11; 19 of bank 2 with DB1M; 23 of bank 2 on 2 MB), writes the record there, and a new
    board on the same flash reads it back. The core stalls for the erase only where the log shares the code's
    bank; on the dual-bank maps the code runs through it. The old image erased SNB 11 whatever the map: on
    DB1M a sector that does not exist (the run stops), on 2 MB the code's own bank (a stall)."""
    from pymavlink.dialects.v20 import common as m2

    kb, db1m, log, base, sectors, one_bank = MAPS[name]
    f = tmp_path / "flash.bin"
    _full_sector_log(f)
    args = {"flash_kb": kb, "db1m": db1m, "flash_timing": FAST_ERASE}
    disarm = m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    lp, out = _param_session(elf, f, args, [disarm, m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.006, 9)],
                             5_000_000)
    b = lp.board
    (t0, t1, what), = [x for x in b.flash.busy if x[2].startswith("erase")]
    assert what == f"erase sector {sectors[1]}"
    stalled = [s for s in b.m.stalls if s[1] - s[0] >= (t1 - t0) - 10**6]
    assert bool(stalled) == one_bank, b.m.stalls
    assert [round(m.param_value, 6) for m in out if m.get_type() == "PARAM_VALUE"
            and m.param_id == "GATE_NOISE_M"][-1] == 0.006
    raw = f.read_bytes()[128 * 1024:]
    assert struct.unpack("<I", raw[:4])[0] >> 16 == 0xA5C0                    # the record in sector 1 of the log
    lp, out = _param_session(elf, f, args, [m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1)],
                             4_500_000)
    assert [round(m.param_value, 6) for m in out if m.get_type() == "PARAM_VALUE"
            and m.param_id == "GATE_NOISE_M"][-1] == 0.006


def test_an_unknown_flash_map_refuses_the_log(elf):
    """A 512 KB part (F_SIZE 512: no sectors 10, 11): the image uses no parameter flash at all, says so once
    ("flash map unknown, not stored"), and a PARAM_SET still applies in RAM and is answered. The old image read
    the log at 0x080C0000, which this part does not have: the run stopped there."""
    from pymavlink.dialects.v20 import common as m2

    lp, out = _param_session(elf, None, {"flash_kb": 512},
                             [m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.006, 9)], 6_000_000)
    b = lp.board
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert texts.count("ABC: params: flash map unknown, not stored") == 1
    assert not [t for t in texts if "flash write failed" in t]
    assert [round(m.param_value, 6) for m in out if m.get_type() == "PARAM_VALUE"
            and m.param_id == "GATE_NOISE_M"][-1] == 0.006
    assert [w for _, _, w in b.flash.busy if w != "option bytes"] == [] and b.flash.programs == 0
    assert b.board_diag()["init_errors"] == 0


# ---- item 6: the erase does not stop the superloop where the log has a bank of its own --------------------

LSI_MAX_HZ = 47_000             # DS9405: the LSI's maximum, the watchdog's shortest timeout (340 ms)


def test_erase_in_bank_2_loses_no_uplink_byte(elf, tmp_path):
    """A 1 MB part with DB1M, the flash at DS9405's maximum (2 s a 128 KB sector) and the fastest LSI: a
    PARAM_SET that needs a sector erase starts it in bank 2 and returns; the superloop goes on (sensor, control
    steps, telemetry, the watchdog refreshed at its own timeout, nothing stretched) and polls BSY. 320 bytes
    of uplink (ten PARAM_REQUEST_READs, more than the 128-byte RX ring) sent during the erase are all read and
    answered, none overrun; a second PARAM_SET during the erase is applied and answered at once, and the record
    written after the erase holds it. The blocking erase (the old flash.c) kept the superloop in its BSY loop
    for the 2 s: the ring filled and the rest of the burst was lost."""
    from pymavlink.dialects.v20 import common as m2
    from codegen.profile import load_profile
    from host.plant import load_plant
    from host.vboard.clock import ParamFlash
    from host.vboard.loop import ElfLoop, telem_counters

    f = tmp_path / "flash.bin"
    _full_sector_log(f)
    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf,
                 board_args={"param_file": f, "flash_kb": 1024, "db1m": True, "flash_timing": "max",
                             "lsi_hz": LSI_MAX_HZ})
    lp.boot()
    lp.run_until_us(4_000_000)
    b = lp.board
    gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    disarm = m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    b.usart.give(disarm.pack(gcs) + m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.006, 9).pack(gcs))
    b.wait_for(lambda: [x for x in b.flash.busy if x[2].startswith("erase")], 1_000_000, "the erase")
    (t0, t1, what), = [x for x in b.flash.busy if x[2].startswith("erase")]
    assert what == "erase sector 19" and (t1 - t0) / PS_PER_MS == 2000.0
    n_tx, loops0, d0, ore0 = len(b.usart.tx_bytes), b.loop_entries, b.board_diag(), b.usart.rx_overruns
    rx0 = telem_counters(b)["rx_frames"]
    reads = b"".join(m2.MAVLink_param_request_read_message(1, 1, b"", k).pack(gcs) for k in range(10))
    assert len(reads) > 128
    b.usart.give(reads + m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.007, 9).pack(gcs))
    lp.run_until_us(t1 / 1e6 - 100_000)                     # still erasing
    pv = _sent(b, n_tx, "PARAM_VALUE")
    d, frames = b.board_diag(), telem_counters(b)["rx_frames"] - rx0
    print(f"\nerase 2000 ms in bank 2: {b.loop_entries - loops0} superloop passes during it, {len(reads)} uplink "
          f"bytes in {frames} frames read, {len(pv)} PARAM_VALUEs, {b.usart.rx_overruns - ore0} overruns; "
          f"watchdog slack {b.iwdg.min_slack_ps / PS_PER_MS:.0f} ms")
    assert b.flash.bsy_until > b.m.now_ps()                 # the erase still runs
    assert frames == 11                                      # every frame of the burst read
    assert b.usart.rx_overruns == ore0 and d["uart_rx_dropped"] == d0["uart_rx_dropped"]
    assert [round(m.param_value, 6) for m in pv if m.param_id == "GATE_NOISE_M"][-1] == 0.007   # the second set
    assert b.loop_entries - loops0 > 1000                     # the superloop ran (1 kHz) through the erase
    assert not [s for s in b.m.stalls if s[1] > t0 and s[1] - s[0] > 10**9]   # no stall of the erase's length
    assert not [n for n in b.flash.notes if "while BSY" in n]                  # FLASH_CR left alone meanwhile
    lp.run_until_us(t1 / 1e6 + 4_000_000)
    assert set(range(10)) <= {m.param_index for m in _sent(b, n_tx, "PARAM_VALUE")}   # every read answered (paced)
    assert b.m.reset_log == [] and b.iwdg.expiries == 0
    assert b.iwdg.timeout_ps() < 400 * PS_PER_MS              # never stretched (340 ms at 47 kHz)
    raw = f.read_bytes()[ParamFlash.SECTOR:]
    magic, seq, n = struct.unpack("<3I", raw[:12])
    assert magic >> 16 == 0xA5C0                              # the record, after the erase, in sector 19
    i_noise = _noise_index()
    assert round(struct.unpack("<f", raw[12 + 4 * i_noise:16 + 4 * i_noise])[0], 6) == 0.007
    assert b.flash.cache_resets and b.flash.erases == 1


def _sent(b, start, kind):
    """The frames of type kind the image sent from byte `start` of its USART output (which may be inside a frame)."""
    from pymavlink.dialects.v20 import common as m2

    rx = m2.MAVLink(None)
    rx.robust_parsing = True
    return [m for m in rx.parse_buffer(bytes(b.usart.tx_bytes[start:])) or [] if m.get_type() == kind]


def _noise_index():
    from codegen.contract import PARAMS

    return [q.name for q in PARAMS].index("GATE_NOISE_M")
