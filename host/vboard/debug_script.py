"""A debugger's event handlers on the virtual board: the OpenOCD script of firmware_stm32/debug/ read and run.

Only the subset of OpenOCD's Tcl that script uses is understood, line by line; anything else is refused
in one line naming the file and line:

    $_TARGETNAME configure -event halted|resumed {     an event handler, closed by a line `}`
    set ::NAME [read_memory ADDR 32 1]                  a word read over the bus into a global
    mww ADDR VALUE|$::NAME                              a word write
    mmw ADDR SETBITS CLEARBITS                          read, clear, set, write back (OpenOCD's mem_helper)
    if {[info exists ::NAME]} {                         the lines up to `}` only when NAME was set

Comments (#) and blank lines are skipped. The globals live as long as the debugger (`env`, kept by the board).
"""
from __future__ import annotations

import re
from pathlib import Path

from .elf import VBoardError

_NUM = r"(0x[0-9A-Fa-f]+|\d+)"
_EVENT = re.compile(r"^\$_TARGETNAME\s+configure\s+-event\s+(halted|resumed)\s+\{$")
_SET = re.compile(rf"^set\s+::(\w+)\s+\[read_memory\s+{_NUM}\s+32\s+1\]$")
_MWW = re.compile(rf"^mww\s+{_NUM}\s+({_NUM[1:-1]}|\$::\w+)$")
_MMW = re.compile(rf"^mmw\s+{_NUM}\s+{_NUM}\s+{_NUM}$")
_IF = re.compile(r"^if\s+\{\[info\s+exists\s+::(\w+)\]\}\s+\{$")


def load(path: str | Path) -> dict:
    """{"halted": [...], "resumed": [...]}: the statements of each handler (("set", name, addr), ("mww", addr,
    value or "$name"), ("mmw", addr, set, clear), ("if", name, [...]))."""
    path = Path(path)
    if not path.is_file():
        raise VBoardError(f"{path}: no such debugger script")
    out: dict = {"halted": [], "resumed": []}
    stack: list = []                                  # the open blocks' statement lists
    for n, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        where = f"{path.name}:{n}"
        if not stack:
            m = _EVENT.match(line)
            if not m:
                raise VBoardError(f"{where}: not an event handler ($_TARGETNAME configure -event halted|resumed {{)")
            stack.append(out[m.group(1)])
            continue
        if line == "}":
            stack.pop()
            continue
        if m := _SET.match(line):
            stack[-1].append(("set", m.group(1), int(m.group(2), 0)))
        elif m := _MWW.match(line):
            v = m.group(2)
            stack[-1].append(("mww", int(m.group(1), 0), v[3:] if v.startswith("$::") else int(v, 0)))
        elif m := _MMW.match(line):
            stack[-1].append(("mmw", int(m.group(1), 0), int(m.group(2), 0), int(m.group(3), 0)))
        elif m := _IF.match(line):
            block: list = []
            stack[-1].append(("if", m.group(1), block))
            stack.append(block)
        else:
            raise VBoardError(f"{where}: not understood by the virtual board's debugger: {line}")
    if stack:
        raise VBoardError(f"{path.name}: a block is not closed")
    return out


def run(stmts: list, board, env: dict) -> None:
    """Run a handler's statements: reads and writes over the bus as the debugger makes them (board.peek/poke)."""
    for st in stmts:
        if st[0] == "set":
            env[st[1]] = board.peek(st[2])
        elif st[0] == "mww":
            v = st[2]
            if isinstance(v, str):
                if v not in env:
                    raise VBoardError(f"debugger script: can't read \"::{v}\": no such variable")
                v = env[v]
            board.poke(st[1], v)
        elif st[0] == "mmw":
            board.poke(st[1], (board.peek(st[1]) & ~st[3]) | st[2])
        elif st[0] == "if":
            if st[1] in env:
                run(st[2], board, env)
