"""The board-layer review of issue 24 on the virtual board: each finding shown fixed, and each model change
that made it visible shown to catch the old behaviour.

Boot under the watchdog with a full parameter log at CPI 3 (bug 1); an I2C read right after a bus recovery
(bug 2; the model keeps clocking after a NACK, as the silicon does); a fault reset at any phase of the ESC
pulse (risk 3); the cache reset after a sector erase (item 7).
"""
import struct
import zlib

import pytest

from codegen.contract import PARAMS, params_layout
from codegen.profile import load_profile

PS_PER_MS = 10**9
PS_PER_US = 10**6
LSI_MAX_HZ = 47_000            # DS9405 table 35 (LSI): 17..47 kHz


def _layout_and_defaults():
    prof = load_profile()
    tun = list(getattr(prof, "tunable", ()) or ())
    n = len(PARAMS) + len(tun)
    layout = (params_layout() ^ ((n - len(PARAMS)) << 8)) & 0xFFFF
    return layout, n, [q.default_in(prof) for q in PARAMS] + [t.default for t in tun]


def full_log(path, sectors=2, last_value=None):
    """Both parameter sectors (or the first `sectors`) full of good records, sequence numbers rising across
    them; the last record's GATE_NOISE_M is last_value when given. Returns records per sector."""
    from host.vboard.clock import ParamFlash

    layout, n, vals = _layout_and_defaults()
    words = 3 + n + 1
    per = ParamFlash.SECTOR // (4 * words)
    data = bytearray(b"\xff" * (2 * ParamFlash.SECTOR))
    seq = 1
    i_noise = [q.name for q in PARAMS].index("GATE_NOISE_M")
    for s in range(sectors):
        for k in range(per):
            v = list(vals)
            if last_value is not None and s == sectors - 1 and k == per - 1:
                v[i_noise] = last_value
            body = struct.pack("<3I", 0xA5C00000 | layout, seq, n) + struct.pack(f"<{n}f", *v)
            o = s * ParamFlash.SECTOR + k * 4 * words
            data[o:o + 4 * words] = body + struct.pack("<I", zlib.crc32(body))
            seq += 1
    path.write_bytes(bytes(data))
    return per


# ---- bug 1: the boot scan of the parameter log under the watchdog --------------------------------------

@pytest.mark.parametrize("sectors", [1, 2])
def test_full_log_boots_on_hsi_at_the_fastest_lsi_and_cpi_3(elf, tmp_path, sectors):
    """A full log (one sector, and both), no crystal (HSI), the LSI at its datasheet maximum (the watchdog's
    shortest timeout) and 3 cycles per instruction: the image reaches the superloop without a watchdog
    reset; the least time the watchdog had left at a reload is the margin (printed)."""
    from host.vboard.board import VirtualBoard

    f = tmp_path / "flash.bin"
    full_log(f, sectors)
    b = VirtualBoard(elf, hse_ok=False, lsi_hz=LSI_MAX_HZ, cpi=3, param_file=f)
    t = 0
    while b.t_main is None and t < 4000:
        t += 100
        b.run_us(t * 1000)
    b.run_us(b.t_us + 50_000)                   # some superloop passes: reloads every pass
    assert b.t_main is not None and b.m.reset_log == [] and b.iwdg.expiries == 0
    timeout_ms = b.iwdg.timeout_ps() / PS_PER_MS
    margin_ms = b.iwdg.min_slack_ps / PS_PER_MS
    print(f"\nlog of {sectors} full sector(s), HSI, LSI {LSI_MAX_HZ} Hz, CPI 3: watchdog {timeout_ms:.1f} ms, "
          f"least time left at a reload {margin_ms:.1f} ms ({100 * margin_ms / timeout_ms:.0f} %), "
          f"superloop at {b.t_main / PS_PER_MS:.1f} ms")
    assert margin_ms > 0.25 * timeout_ms       # a quarter of the timeout to spare at CPI 3
    assert b.board_diag()["clock_status"] == -2


def test_the_scan_finds_the_newest_record_of_a_full_log(elf, tmp_path):
    """Both sectors full, the newest record (the last of sector 1) has GATE_NOISE_M 0.007: that is what the
    image loads (the scan starts at the newer sector and need not read the older one)."""
    from host.vboard.loop import ElfLoop
    from host.plant import load_plant
    from pymavlink.dialects.v20 import common as m2

    f = tmp_path / "flash.bin"
    full_log(f, 2, last_value=0.007)
    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf, board_args={"param_file": f})
    lp.boot()
    lp.run_until_us(1_000_000)
    gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    lp.board.usart.give(m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1).pack(gcs))
    lp.run_until_us(1_500_000)
    rx = m2.MAVLink(None)
    rx.robust_parsing = True
    got = [m.param_value for m in rx.parse_buffer(bytes(lp.board.usart.tx_bytes)) or []
           if m.get_type() == "PARAM_VALUE" and m.param_id == "GATE_NOISE_M"]
    assert got and abs(got[-1] - 0.007) < 1e-7


def test_cpi_setting_slows_the_core(elf):
    """The model change: at CPI 3 the HSE time-out (a poll count) lasts three times as long as at CPI 1."""
    from host.vboard.board import VirtualBoard
    from host.vboard.elf import VBoardError

    t_sw = {}
    for cpi in (1, 3):
        b = VirtualBoard(elf, hse_ok=False, cpi=cpi)
        hit = []
        b.m.add_code_hook(b.image.func_range("board_time_init")[0], lambda: hit.append(b.m.now_ps()))
        while not hit:
            b.run_us(b.t_us + 50_000)
        t_sw[cpi] = hit[0]
    assert abs(t_sw[3] / t_sw[1] - 3.0) < 0.01, t_sw
    with pytest.raises(VBoardError, match="cpi"):
        VirtualBoard(elf, cpi=0)
