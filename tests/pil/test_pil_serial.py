"""The board's PIL image on the virtual board, in-process (the serial runs over a pty are in
tests/vboard/test_pil_pty.py): the DWT cycle counter it reads against the emulated core's own instruction
count of the same steps, the protocol's at-most-once rule, and the CLI's refusals."""
import shutil
import struct
import subprocess
import sys
import zlib

import pytest

pytestmark = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="needs arm-none-eabi-gcc")


@pytest.fixture(scope="module")
def image():
    pytest.importorskip("unicorn")
    from codegen.profile import load_profile
    from host.pil.serial_build import build_serial_image

    return build_serial_image(load_profile("paper"))


class BoardLink:
    """Requests straight into the virtual board's USART1 (no pty): for the checks of the image itself."""

    def __init__(self, elf, cpi=1):
        from pymavlink.dialects.v20 import common

        from host.vboard.board import VirtualBoard

        self.b = VirtualBoard(elf, cpi=cpi)
        self.b.run_us(300_000)                     # boot (the first boot programs the BOR option byte)
        self.tx = common.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = common.MAVLink(None)

    def raw(self, op, seq, body=b""):
        from host.pil.serial_link import PAYLOAD_TYPE

        p = bytes([op]) + struct.pack("<I", seq) + body
        frame = self.tx.tunnel_encode(1, 191, PAYLOAD_TYPE, len(p), list(p.ljust(128, b"\0"))).pack(self.tx)
        n0 = len(self.b.usart.tx_bytes)
        self.b.usart.give(frame)
        got = []
        t_end = self.b.t_us + 200_000
        while not got and self.b.t_us < t_end:
            self.b.run_us(self.b.t_us + 2000)
            got = [m for m in self.rx.parse_buffer(bytes(self.b.usart.tx_bytes[n0:])) or [] if m.get_type() == "TUNNEL"]
            n0 = len(self.b.usart.tx_bytes)
        assert got, "no reply from the PIL image"
        m = got[0]
        p = bytes(m.payload[:m.payload_length])
        assert struct.unpack("<I", p[1:5])[0] == seq
        return p[0], p[5:]


def _steps_body(inputs):
    return bytes([len(inputs)]) + b"".join(struct.pack("<ii", z, zd) for z, zd in inputs)


INPUTS = [(1_000_000 + 20_000 * i, 1_500_000) for i in range(7)] + [(-2**31, 2**31 - 1), (0, 0), (9_000_000, 100)] + \
         [(1_200_000, 1_200_000)] * 4


@pytest.mark.parametrize("cpi", [1, 3])
def test_dwt_cycles_are_the_emulated_instruction_count_times_cpi(image, cpi):
    """DWT_CYCCNT around abc_step on the virtual board vs host/pil's own count of the same steps' instructions
    (the PIL emulator, the same controller object code): cycles = cpi * instructions + a constant of the
    bracket (the reads' block tails: docs/pil.md), the same for every step, whatever the step's path."""
    from codegen.profile import load_profile
    from host.pil import ArmController

    lk = BoardLink(image.elf, cpi=cpi)
    op, r = lk.raw(5, 7, _steps_body(INPUTS))
    assert op == 0x85 and r[0] == len(INPUTS)
    cycles = [struct.unpack("<I", r[5 + 8 * i: 9 + 8 * i])[0] for i in range(len(INPUTS))]
    arm = ArmController(load_profile("paper"), fd=image.design)
    st = arm.init()
    for z, zd in INPUTS:
        st = arm.step(st, z, zd)
    instr = arm.step_instructions
    assert len(set(instr)) > 3                       # the steps took different paths
    offsets = {c - cpi * n for c, n in zip(cycles, instr)}
    assert len(offsets) == 1, (cycles, instr)
    assert 0 <= abs(offsets.pop()) <= 8 * cpi


def test_a_repeated_request_is_answered_from_the_stored_reply_not_run_again(image):
    """At most once: the same STEPS request twice (a reply lost on the link) gives the same reply and the
    state advanced once; a new sequence number runs the step again and the state moves on."""
    from codegen.profile import load_profile
    from codegen.variants import variant_for
    from host.pil.serial_link import StateCodec

    prof = load_profile("paper")
    lk = BoardLink(image.elf)
    op, r = lk.raw(2, 1)                             # INIT
    twin = variant_for(prof).twin(prof, image.design)
    codec = StateCodec(prof, image.design)
    sp = twin.init()
    assert struct.unpack("<I", r[:4])[0] == zlib.crc32(codec.pack(sp))
    body = _steps_body(INPUTS[:3])
    _, r1 = lk.raw(5, 2, body)
    _, r2 = lk.raw(5, 2, body)
    assert r1 == r2
    for z, zd in INPUTS[:3]:
        sp = twin.step(sp, z, zd)
    assert struct.unpack("<I", r1[1 + 8 * 3: 5 + 8 * 3])[0] == zlib.crc32(codec.pack(sp))
    _, r3 = lk.raw(5, 3, body)
    for z, zd in INPUTS[:3]:
        sp = twin.step(sp, z, zd)
    assert struct.unpack("<I", r3[1 + 8 * 3: 5 + 8 * 3])[0] == zlib.crc32(codec.pack(sp))
    assert r3 != r1
    op, r = lk.raw(5, 4, bytes([99]))               # a malformed request: refused, nothing run
    assert op == 0xFF and r == b""


def test_pil_port_that_does_not_exist_one_line_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "host.cli", "pil", "--port", str(tmp_path / "ttyUSB9"), "--steps", "10"],
                       capture_output=True, text=True)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "--port" in lines[0] and "cannot open" in lines[0] and "board --pty" in lines[0]
    assert p.stdout == ""
