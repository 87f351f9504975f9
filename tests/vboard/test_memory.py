"""Static RAM of the image (issue 15): the stack bound from the call graph holds the measured stack,
the map-file breakdown adds up to the ELF's sections, the MAVLink checksum table covers what the
application parses."""
import re
import subprocess
from pathlib import Path

import pytest

from codegen.errors import AbcDepthError
from codegen.profile import load_profile
from codegen.resources import firmware_dir
from host.memory_map import read_map, totals
from host.plant import load_plant
from host.stack_usage import EXCEPTION_FRAME_BYTES, analyse, read_callgraph, worst_path

BOARD_CONFIG = firmware_dir() / "board" / "board_config.h"
PAINT = 0xA5A5A5A5


def _analysis(elf: Path) -> dict:
    return analyse(elf.parent / "fw", elf, BOARD_CONFIG)


def test_stack_bound_fits_the_stack(elf):
    r = _analysis(elf)
    assert r["main"]["path"][0].startswith("Reset_Handler") and r["main"]["path"][1].startswith("main")
    # every priority level that can preempt adds its path and a frame; the fault handlers start afresh
    assert {n["handler"] for n in r["interrupts"]} >= {"SysTick_Handler", "USART1_IRQHandler"}
    assert all(n["frame"] == EXCEPTION_FRAME_BYTES for n in r["interrupts"])
    assert r["worst_case_bytes"] == r["main"]["bytes"] + sum(n["bytes"] + n["frame"] for n in r["interrupts"])
    assert r["worst_case_bytes"] <= r["stack_bytes"], r
    # the bound of the whole is at least the bound of each part it contains
    graph = read_callgraph(elf.parent / "fw")
    from host.stack_usage import _disassembly

    asm = _disassembly(elf)
    for part in ("app_step", "telem_poll", "abc_step"):
        assert 0 < worst_path(graph, part, asm).bytes <= r["main"]["bytes"] - 16, part


def test_measured_stack_stays_inside_the_bound(elf):
    """Paint the free stack, run 6 s of depth control with uplink traffic, read the high-water mark."""
    from pymavlink.dialects.v20 import common

    from host.vboard.loop import ElfLoop

    r = _analysis(elf)
    lp = ElfLoop(load_profile(), load_plant(), 0.5, elf)
    lp.run_until_us(1000)
    im, uc = lp.board.image, lp.board.m.uc
    lo, top = im.sym("__stack_start__"), im.sym("_estack")
    sp = uc.reg_read(lp.board.m.A.UC_ARM_REG_SP)
    paint_top = (sp - 256) & ~3
    uc.mem_write(lo, PAINT.to_bytes(4, "little") * ((paint_top - lo) // 4))
    lp.set_setpoint(0.8)
    gcs = common.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs.robust_parsing = True
    for k in range(6):
        lp.run_until_us(1_000_000 * (k + 1))
        lp.board.usart.give(common.MAVLink_command_long_message(
            1, 1, common.MAV_CMD_COMPONENT_ARM_DISARM, k, 1.0 if k % 2 == 0 else 0.0, 0, 0, 0, 0, 0, 0).pack(gcs))
        lp.board.usart.give(common.MAVLink_command_long_message(1, 1, 4242, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs))
        lp.board.usart.give(common.MAVLink_set_position_target_local_ned_message(
            k * 1000, 1, 1, common.MAV_FRAME_LOCAL_NED, 0xFFF8, 0, 0, 0.6 + 0.05 * k, 0, 0, 0, 0, 0, 0, 0, 0).pack(gcs))
    lp.run_until_us(6_500_000)
    words = uc.mem_read(lo, paint_top - lo)
    first = next((i for i in range(0, len(words), 4) if int.from_bytes(words[i:i + 4], "little") != PAINT),
                 len(words))
    used = top - (lo + first)
    assert lp.board.usart.tx_bytes, "no telemetry: the run did not exercise the sender"
    assert 256 < used <= r["worst_case_bytes"], (used, r["worst_case_bytes"])
    print(f"stack: measured {used} B, bound {r['worst_case_bytes']} B, size {r['stack_bytes']} B")


def test_indirect_call_not_listed_is_refused(tmp_path):
    (tmp_path / "x.ci").write_text(
        'graph: { title: "x.c"\n'
        'node: { title: "main" label: "main\\nx.c:1:1\\n8 bytes (static)" }\n'
        'node: { title: "x.c:mystery" label: "mystery\\nx.c:2:1\\n16 bytes (static)" }\n'
        'edge: { sourcename: "main" targetname: "x.c:mystery" }\n'
        'edge: { sourcename: "x.c:mystery" targetname: "__indirect_call" }\n}\n')
    graph = read_callgraph(tmp_path)
    with pytest.raises(AbcDepthError, match="indirect call in mystery"):
        worst_path(graph, "main", {})
    (tmp_path / "x.ci").write_text(
        'graph: { title: "x.c"\n'
        'node: { title: "main" label: "main\\nx.c:1:1\\n8 bytes (static)" }\n'
        'node: { title: "f" label: "f\\nx.c:2:1\\n16 bytes (dynamic)" }\n'
        'edge: { sourcename: "main" targetname: "f" }\n}\n')
    with pytest.raises(AbcDepthError, match="unbounded dynamic frame"):
        worst_path(read_callgraph(tmp_path), "main", {})


def test_map_breakdown_adds_up_to_the_sections(elf):
    rows = read_map(elf.with_suffix(".map"))
    t = totals(rows)
    out = subprocess.run(["arm-none-eabi-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sec = {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\.\S+)\s+(\d+)", out, re.M)}
    flash = sum(sec.get(s, 0) for s in (".isr_vector", ".text", ".rodata", ".ARM.exidx", ".data"))
    assert t["flash"] == flash
    assert t["sram"] == sec[".stack"] + sec[".data"] + sec[".bss"]
    assert t["ccm"] == sec.get(".ccmram", 0)
    assert rows["(stack guard)"]["sram"] == 256
    assert rows["abc_controller.o"]["flash"] > 1000


def test_checksum_table_covers_what_the_application_parses():
    from pymavlink.dialects.v20 import common

    from codegen.telemetry import RECEIVED, generate_mavlink, rx_entries

    used = set()
    for c in (firmware_dir() / "app").glob("*.c"):
        text = c.read_text()
        used |= {m.upper() for m in re.findall(r"mavlink_msg_(\w+)_decode", text)}
        used |= set(re.findall(r"(?:msgid\s*==\s*|case\s+)MAVLINK_MSG_ID_(\w+)", text))
    assert used, "no received message found in the sources: the scan is broken"
    assert used <= set(RECEIVED), sorted(used - set(RECEIVED))
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        rows = rx_entries(generate_mavlink(Path(d)))
    assert [r[0] for r in rows] == sorted(r[0] for r in rows)
    for r in rows:
        cls = common.mavlink_map[r[0]]
        assert r[1] == cls.crc_extra, cls.msgname
