"""Flash and RAM of the firmware image per module, from the linker's map file (issue 15).

Reads the "Linker script and memory map" part of GNU ld's ``-Map`` output: every input section
placed in an output section, with its size and the object it came from.  Flash is what the image
stores (.isr_vector, .text, .rodata, the .data initialisers); SRAM is .stack (its MPU guard counted
apart), .data and .bss; CCM is .ccmram (the reset record).  Alignment fill goes to "(fill)".
``python -m host.memory_map BUILD/abc-depth.map`` prints the table docs/firmware.md shows.
"""
from __future__ import annotations

import re
import sys
from collections import defaultdict
from pathlib import Path

from codegen.errors import AbcDepthError

FLASH = {".isr_vector", ".text", ".rodata", ".ARM.exidx", ".ARM.extab", ".init_array", ".preinit_array"}
SRAM = {".data", ".bss", ".stack"}
CCM = {".ccmram"}

_OUT = re.compile(r"^(\.[\w.]+)\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)")
_IN_FULL = re.compile(r"^ (\S+)\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$")
_IN_NAME = re.compile(r"^ (\.\S+)$")
_IN_REST = re.compile(r"^\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S.*)$")
_FILL = re.compile(r"^ \*fill\*\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)")


def _module(obj: str) -> str:
    m = re.search(r"([^/\\]+\.a)\((.+)\)$", obj)
    if m:
        return f"{m.group(1)}({m.group(2)})"
    return Path(obj).name


def read_map(path: Path) -> dict[str, dict[str, int]]:
    """{module: {"flash": B, "sram": B, "ccm": B}} with "(stack)", "(stack guard)" and "(fill)" rows."""
    text = Path(path).read_text()
    start = text.find("Linker script and memory map")
    if start < 0:
        raise AbcDepthError(f"{path}: not a GNU ld map file (no 'Linker script and memory map')")
    rows: dict[str, dict[str, int]] = defaultdict(lambda: {"flash": 0, "sram": 0, "ccm": 0})
    out = None
    pending = None
    stack_fills = 0

    def add(module: str, size: int):
        if out in FLASH:
            rows[module]["flash"] += size
        elif out in SRAM:
            rows[module]["sram"] += size
            if out == ".data":
                rows[module]["flash"] += size   # its initialiser
        elif out in CCM:
            rows[module]["ccm"] += size

    for line in text[start:].splitlines():
        m = _OUT.match(line)
        if m or (line[:1] == "." and " " not in line.strip()):
            out = (m.group(1) if m else line.strip())
            pending = None
            continue
        f = _FILL.match(line)
        if f:
            size = int(f.group(2), 16)
            if out == ".stack":
                add("(stack guard)" if stack_fills == 0 else "(stack)", size)
                stack_fills += 1
            elif size:
                add("(fill)", size)
            continue
        m = _IN_FULL.match(line)
        if m and m.group(1).startswith(".") or (m and m.group(1) == "COMMON"):
            add(_module(m.group(4)), int(m.group(3), 16))
            pending = None
            continue
        m = _IN_NAME.match(line)
        if m:
            pending = m.group(1)
            continue
        m = _IN_REST.match(line)
        if m and pending is not None:
            add(_module(m.group(3)), int(m.group(2), 16))
            pending = None
    return {k: dict(v) for k, v in rows.items() if any(v.values())}


def totals(rows: dict[str, dict[str, int]]) -> dict[str, int]:
    return {k: sum(r[k] for r in rows.values()) for k in ("flash", "sram", "ccm")}


def table(rows: dict[str, dict[str, int]]) -> str:
    lines = ["| module | flash B | SRAM B | CCM B |", "|---|---:|---:|---:|"]
    for name, r in sorted(rows.items(), key=lambda kv: -(kv[1]["sram"] * 4 + kv[1]["flash"])):
        lines.append(f"| {name} | {r['flash']:,} | {r['sram']:,} | {r['ccm']:,} |")
    t = totals(rows)
    lines.append(f"| **total** | **{t['flash']:,}** | **{t['sram']:,}** | **{t['ccm']:,}** |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m host.memory_map BUILD/abc-depth.map", file=sys.stderr)
        return 2
    print(table(read_map(Path(args[0]))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
