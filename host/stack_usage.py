"""Worst-case stack of the firmware image, from the compiler's call graph (issue 15: static RAM).

The firmware objects are compiled with ``-fcallgraph-info=su`` (firmware_stm32/Makefile): next to
each object GCC writes a ``.ci`` file (VCG) with each function's frame (bytes, static or dynamic)
and its calls.  Library functions without a ``.ci`` (newlib-nano's memcpy, libgcc's 64-bit
division) are read from the ELF's disassembly: the prologue's ``push``/``vpush``/``sub sp`` and
their ``bl`` calls.  An indirect call is resolved through ``INDIRECT`` (call site -> the functions
it can reach on the target); one that is not listed is an error, so a new function pointer cannot
slip past the bound.

The bound is the deepest path from ``Reset_Handler`` plus, for each interrupt that can preempt the
one below it (distinct priorities), its deepest path and an exception frame.  HardFault and
MemManage load a fresh stack pointer first (startup.c), so they start from the top, not on top of
the rest.  ``python -m host.stack_usage BUILD/fw`` prints the breakdown.
"""
from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from codegen.errors import AbcDepthError

# Exception entry on the Cortex-M4 with the FPU: 26 words (R0-R3, R12, LR, PC, xPSR, S0-S15, FPSCR,
# reserved) when the interrupted code had an FP context, plus one alignment word (STKALIGN).
# ARMv7-M ARM B1.5.7; lazy stacking reserves the space even when it does not write it.
EXCEPTION_FRAME_BYTES = 26 * 4 + 4

# Indirect calls on the target: call-site function -> what it can call.  Empty list: the pointer
# is null on the target (the host port's log hook) or the table it walks is empty (checked).
INDIRECT: dict[str, list[str]] = {
    "Reset_Handler": [],            # .preinit_array / .init_array: empty in this image (checked)
    "send_cmd": ["board_i2c_write"],   # ms5837.c through abc_bus_t (board/i2c.c s_bus)
    "cmd_read": ["board_i2c_read"],
    "app_step": [],                 # app->hook: set only by the host port (hal_host.c log_hook)
    "mavlink_frame_char_buffer": [],  # signing's accept_unsigned_callback: set to 0 (telemetry.c)
}

# Interrupt handlers the image may define -> the board_config.h macro of their priority (lower is
# more urgent).  None: runs on a fresh stack (loads _estack first) or never returns to the rest.
HANDLERS: dict[str, str | None] = {
    "SysTick_Handler": "BOARD_SYSTICK_IRQ_PRIORITY",
    "USART1_IRQHandler": "BOARD_UART_IRQ_PRIORITY",
    "USART2_IRQHandler": "BOARD_UART_IRQ_PRIORITY",
    "USART3_IRQHandler": "BOARD_UART_IRQ_PRIORITY",
    "UART4_IRQHandler": "BOARD_UART_IRQ_PRIORITY",
    "USART6_IRQHandler": "BOARD_UART_IRQ_PRIORITY",
    "NMI_Handler": "NMI",           # -2, above everything settable
    "Default_Handler": "DEFAULT",   # BusFault/UsageFault (priority 0) or an unexpected interrupt
    "HardFault_Handler": None,
    "MemManage_Handler": None,
}

_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_BYTES = re.compile(r"\\n(\d+) bytes \(([a-z,]+)\)")


@dataclass
class Func:
    name: str                     # plain name (no file prefix, no .constprop suffix)
    frame: int
    kind: str                     # "static", "dynamic,bounded", "dynamic", "asm"
    calls: list[str] = field(default_factory=list)   # keys into the graph


def _plain(title: str) -> str:
    return title.rsplit(":", 1)[-1].split(".")[0]


def read_callgraph(build: Path) -> dict[str, Func]:
    """Every function with a frame in the .ci files under build, keyed by its .ci title."""
    graph: dict[str, Func] = {}
    edges: list[tuple[str, str]] = []
    files = sorted(Path(build).rglob("*.ci"))
    if not files:
        raise AbcDepthError(f"no .ci files under {build}: build the firmware with -fcallgraph-info=su "
                            "(firmware_stm32/Makefile does)")
    for ci in files:
        text = ci.read_text()
        for title, label in _NODE.findall(text):
            m = _BYTES.search(label)
            if m:
                graph[title] = Func(_plain(title), int(m.group(1)), m.group(2))
        edges += _EDGE.findall(text)
    for src, dst in edges:
        if src in graph:
            graph[src].calls.append(dst)
    return graph


def _disassembly(elf: Path) -> dict[str, list[str]]:
    out = subprocess.run(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", str(elf)],
                         capture_output=True, text=True, check=True).stdout
    funcs: dict[str, list[str]] = {}
    cur = None
    for line in out.splitlines():
        m = re.match(r"^[0-9a-f]+ <([^>]+)>:$", line)
        if m:
            cur = m.group(1)
            funcs[cur] = []
        elif cur is not None and "\t" in line:
            funcs[cur].append(line.split("\t", 1)[1].strip())
    return funcs


def _asm_func(name: str, insns: list[str]) -> Func:
    """Frame of a library function from its prologue; its direct calls from bl/b.w to symbols."""
    frame = 0
    calls = []
    for ins in insns:
        op, _, args = ins.replace("\t", " ", 1).partition(" ")
        op = op.split(".")[0]
        args = args.split("@")[0].strip()
        if op == "push" or (op == "stmdb" and args.startswith("sp!")):
            frame += 4 * len(re.findall(r"\b(?:r\d+|lr|ip|fp|sl)\b", args.split("{", 1)[-1]))
        elif op == "vpush":
            regs = [int(r) for r in re.findall(r"d(\d+)", args)]
            frame += 8 * (regs[-1] - regs[0] + 1 if "-" in args else len(regs))
        elif op in ("sub", "subw") and (args.startswith("sp, sp, #") or args.startswith("sp, #")):
            frame += int(args.rsplit("#", 1)[1].split()[0], 0)
        wb = re.search(r"\[sp, #-(\d+)\]!", args)   # str/strd with pre-indexed writeback
        if wb:
            frame += int(wb.group(1))
        m = re.search(r"<([^>+]+)>", args)
        if op in ("bl", "blx") and m:
            calls.append(m.group(1))
    return Func(name, frame, "asm", calls)


@dataclass
class Bound:
    path: list[tuple[str, int]]   # (function, frame) from the root down

    @property
    def bytes(self) -> int:
        return sum(f for _, f in self.path)


def worst_path(graph: dict[str, Func], root: str, asm: dict[str, list[str]]) -> Bound:
    by_name: dict[str, list[str]] = {}
    for key, f in graph.items():
        by_name.setdefault(f.name, []).append(key)
    memo: dict[str, Bound] = {}
    lib: dict[str, Func] = {}

    def resolve(target: str, caller: Func) -> list[str]:
        if target == "__indirect_call":
            if caller.name not in INDIRECT:
                raise AbcDepthError(f"indirect call in {caller.name} is not in host/stack_usage.py INDIRECT; "
                                    "add the functions it can reach on the target")
            return [k for t in INDIRECT[caller.name] for k in _keys(t)]
        return _keys(target)

    def _keys(target: str) -> list[str]:
        if target in graph:
            return [target]
        name = _plain(target)
        if name.startswith("__builtin_"):
            name = name[len("__builtin_"):]
        if name in by_name:
            return by_name[name]
        if name not in lib:
            if name not in asm:
                return []          # inlined away, or not linked: not on the target
            lib[name] = _asm_func(name, asm[name])
            graph["lib:" + name] = lib[name]
            by_name[name] = ["lib:" + name]
        return ["lib:" + name]

    def visit(key: str, stack: tuple[str, ...]) -> Bound:
        if key in memo:
            return memo[key]
        if key in stack:
            raise AbcDepthError(f"recursion through {graph[key].name}: no static stack bound")
        f = graph[key]
        if f.kind == "dynamic":
            raise AbcDepthError(f"{f.name} has an unbounded dynamic frame (alloca or a VLA)")
        best = Bound([])
        for t in f.calls:
            for k in resolve(t, f):
                b = visit(k, stack + (key,))
                if b.bytes > best.bytes:
                    best = b
        memo[key] = Bound([(f.name, f.frame)] + best.path)
        return memo[key]

    keys = _keys(root)
    if not keys:
        raise AbcDepthError(f"{root} not found in the call graph or the ELF")
    return max((visit(k, ()) for k in keys), key=lambda b: b.bytes)


def _priorities(board_config: Path) -> dict[str, int]:
    text = board_config.read_text()
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"#define\s+(BOARD_\w+_PRIORITY)\s+(\d+)", text)}


def _defined_handlers(elf: Path) -> list[str]:
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as fh:
        ef = ELFFile(fh)
        syms = {s.name: s["st_value"] for s in ef.get_section_by_name(".symtab").iter_symbols()
                if s["st_info"]["type"] == "STT_FUNC"}
        init = [ef.get_section_by_name(n) for n in (".preinit_array", ".init_array")]
        if any(s is not None and s.data_size > 0 for s in init):
            raise AbcDepthError("the image has constructors (.init_array): list them in host/stack_usage.py INDIRECT")
    default = syms.get("Default_Handler")
    out = []
    for name, addr in syms.items():
        if name.endswith("_Handler") or name.endswith("_IRQHandler"):
            if name != "Default_Handler" and addr == default:
                continue          # a weak alias of Default_Handler
            if name == "Reset_Handler":
                continue
            if name not in HANDLERS:
                raise AbcDepthError(f"interrupt handler {name} is not in host/stack_usage.py HANDLERS; "
                                    "give it its priority macro")
            out.append(name)
    return out


def _stack_symbols(elf: Path) -> dict[str, int]:
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as fh:
        ef = ELFFile(fh)
        return {s.name: s["st_value"] for s in ef.get_section_by_name(".symtab").iter_symbols()
                if s.name in ("__stack_size__", "__stack_start__", "_estack", "__stack_guard_start__")}


def analyse(build: Path, elf: Path, board_config: Path) -> dict:
    """The worst-case stack of the image: main path, each preemption level, total, and the stack size."""
    graph = read_callgraph(build)
    asm = _disassembly(elf)
    main = worst_path(graph, "Reset_Handler", asm)
    prio = _priorities(board_config)
    levels: dict[int, tuple[str, Bound]] = {}
    fresh = []
    for h in _defined_handlers(elf):
        macro = HANDLERS[h]
        b = worst_path(graph, h, asm)
        if macro is None:
            fresh.append((h, b))
            continue
        p = {"NMI": -2, "DEFAULT": 0}.get(macro, prio.get(macro))
        if p is None:
            raise AbcDepthError(f"{macro} not found in {board_config.name}")
        if p not in levels or b.bytes > levels[p][1].bytes:
            levels[p] = (h, b)
    nested = [{"handler": h, "priority": p, "bytes": b.bytes, "frame": EXCEPTION_FRAME_BYTES,
               "path": [n for n, _ in b.path]} for p, (h, b) in sorted(levels.items(), reverse=True)]
    total = main.bytes + sum(n["bytes"] + n["frame"] for n in nested)
    syms = _stack_symbols(elf)
    size = syms["_estack"] - syms["__stack_start__"]
    return {"main": {"bytes": main.bytes, "path": [f"{n} ({f})" for n, f in main.path]},
            "interrupts": nested,
            "fresh_stack": [{"handler": h, "bytes": b.bytes + EXCEPTION_FRAME_BYTES} for h, b in fresh],
            "worst_case_bytes": total, "stack_bytes": size,
            "margin_bytes": size - total}


def main(argv: list[str] | None = None) -> int:
    import json

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m host.stack_usage BUILD_DIR  (the firmware build: BUILD/fw with abc-depth.elf)",
              file=sys.stderr)
        return 2
    build = Path(args[0])
    from codegen.resources import firmware_dir

    r = analyse(build, build / "abc-depth.elf", firmware_dir() / "board" / "board_config.h")
    print(json.dumps(r, indent=2))
    return 0 if r["margin_bytes"] >= 0 else 1


if __name__ == "__main__":
    sys.exit(main())
