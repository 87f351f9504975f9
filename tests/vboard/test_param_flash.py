"""The parameter log through the flashed image: board/flash.c's unlock, program and sector erase against
the FLASH interface model, the sectors kept in a file across boards (a power cycle)."""
import struct
import zlib

from pymavlink.dialects.v20 import common as m2

from codegen.contract import PARAMS, params_layout
from codegen.profile import load_profile
from host.plant import load_plant
from host.vboard.clock import ParamFlash
from host.vboard.loop import ElfLoop


def session(elf, pfile, *msgs, until_us=5_000_000):
    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf, board_args={"param_file": pfile})
    lp.boot()
    lp.run_until_us(4_000_000)
    gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    for m in msgs:
        lp.board.usart.give(m.pack(gcs))
    lp.run_until_us(until_us)
    rx = m2.MAVLink(None)
    rx.robust_parsing = True
    out = rx.parse_buffer(bytes(lp.board.usart.tx_bytes)) or []
    assert lp.board.m.fault is None, lp.board.m.fault
    return lp, out


def values(out, name):
    return [m.param_value for m in out if m.get_type() == "PARAM_VALUE" and m.param_id == name]


def test_a_set_parameter_survives_a_power_cycle_of_the_board(elf, tmp_path):
    f = tmp_path / "flash.bin"
    lp, out = session(elf, f, m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.004, 9))
    assert abs(values(out, "GATE_NOISE_M")[-1] - 0.004) < 1e-7
    assert lp.board.flash.programs > 0 and lp.board.flash.erases == 0 and f.stat().st_size == 2 * ParamFlash.SECTOR
    lp, out = session(elf, f, m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1))
    assert abs(values(out, "GATE_NOISE_M")[-1] - 0.004) < 1e-7 and lp.board.flash.programs == 0


def test_a_full_sector_is_erased_and_the_log_goes_on_in_the_other(elf, tmp_path):
    """Sector 0 filled with good records (the last: GATE_NOISE_M 0.005), sector 1 with old junk: the next
    PARAM_SET (disarmed: the thruster is at neutral) erases sector 1 (SER, SNB 11, STRT) and writes there."""
    prof = load_profile()
    n = len(PARAMS) + len(getattr(prof, "tunable", ()) or ())
    layout = (params_layout() ^ ((n - len(PARAMS)) << 8)) & 0xFFFF
    defaults = [q.default_in(prof) for q in PARAMS] + [t.default for t in (getattr(prof, "tunable", ()) or ())]
    i = [q.name for q in PARAMS].index("GATE_NOISE_M")
    words = 3 + n + 1
    per_sector = ParamFlash.SECTOR // (4 * words)
    data = bytearray(b"\xff" * (2 * ParamFlash.SECTOR))
    for k in range(per_sector):
        vals = list(defaults)
        vals[i] = 0.005 if k == per_sector - 1 else 0.003
        body = struct.pack("<3I", 0xA5C00000 | layout, k + 1, n) + struct.pack(f"<{n}f", *vals)
        data[k * 4 * words:(k + 1) * 4 * words] = body + struct.pack("<I", zlib.crc32(body))
    data[ParamFlash.SECTOR:ParamFlash.SECTOR + 8] = b"\x00" * 8          # sector 1: not blank
    f = tmp_path / "flash.bin"
    f.write_bytes(bytes(data))
    disarm = m2.MAVLink_command_long_message(1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    lp, out = session(elf, f, m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1), disarm,
                      m2.MAVLink_param_set_message(1, 1, b"GATE_NOISE_M", 0.006, 9), until_us=6_000_000)
    assert [round(v, 6) for v in values(out, "GATE_NOISE_M")] == [0.005, 0.006]   # the newest of sector 0, then the set
    assert lp.board.flash.erases == 1
    raw = f.read_bytes()[ParamFlash.SECTOR:]
    magic, seq, count = struct.unpack("<3I", raw[:12])
    assert (magic, seq, count) == (0xA5C00000 | layout, per_sector + 1, n)
    assert struct.unpack("<I", raw[4 * (words - 1):4 * words])[0] == zlib.crc32(raw[:4 * (words - 1)])
    assert raw[4 * words:] == b"\xff" * (ParamFlash.SECTOR - 4 * words)          # erased behind it
    lp, out = session(elf, f, m2.MAVLink_param_request_read_message(1, 1, b"GATE_NOISE_M", -1))
    assert round(values(out, "GATE_NOISE_M")[-1], 6) == 0.006
