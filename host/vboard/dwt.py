"""The Cortex-M4's DWT cycle counter (ARMv7-M ARM C1.8: DWT_CTRL 0xE0001000, DWT_CYCCNT 0xE0001004)
and its enable, DEMCR.TRCENA (0xE000EDFC bit 24, C1.6.5; the SCS model holds DEMCR).

CYCCNT counts HCLK cycles while DEMCR.TRCENA and DWT_CTRL.CYCCNTENA (bit 0) are both set, wrapping at
2^32; a write sets it. The count is the machine's cycle count (core.py `Machine.cycles`: instructions
times the CPI setting, plus the cycles the core slept in WFI or was stalled), so it follows `cpi`.
Sleep cycles are counted as a board with a debugger attached counts them (DBGMCU_CR.DBG_SLEEP keeps
HCLK running); a measurement bracketed with interrupts off (the PIL image's) has none. Granularity:
the machine counts instructions per translated block, at the block's entry, so a read sees the
instructions of the rest of its own block as already done; a bracket (read, work, read) is off by
the difference of the two tails, a few instructions that stay the same for the same code
(docs/pil.md "Cycles on the virtual board"). DWT_CTRL reads NUMCOMP = 4 (bits 31:28) as on the M4;
the comparators, CPICNT and the other profiling counters are not modelled (an access stops the run,
as for every register nobody models). DWT_LAR (0xFB0, CoreSight lock access) takes writes and does
nothing: the M4's DWT is not locked.
"""
from __future__ import annotations

from .core import Stop

NUMCOMP = 4 << 28


class DWT:
    """0xE0001000-0xE0001FFF: CTRL, CYCCNT (and LAR writes)."""

    def __init__(self, m, scs):
        self.m, self.scs = m, scs
        self.reset("power-on")

    def reset(self, cause):
        if cause != "power-on" and hasattr(self, "ctrl"):
            return                           # the debug reset domain: only a power-on reset clears the DWT
        self.ctrl = 0
        self._value = 0                      # CYCCNT at _at (machine cycles), while counting
        self._at = None                      # None: stopped

    def counting(self) -> bool:
        return bool(self.ctrl & 1) and bool(self.scs.demcr >> 24 & 1)

    def cyccnt(self) -> int:
        if self._at is None:
            return self._value
        return (self._value + self.m.cycles - self._at) & 0xFFFFFFFF

    def _update(self, value=None) -> None:
        """Re-base the count (after an enable change or a write)."""
        v = self.cyccnt() if value is None else value & 0xFFFFFFFF
        self._value = v
        self._at = self.m.cycles if self.counting() else None

    def enable_changed(self) -> None:
        self._update()

    def read(self, off, size):
        if off == 0x000:
            return NUMCOMP | (self.ctrl & 0x1)
        if off == 0x004:
            return self.cyccnt()
        raise Stop("unmodelled DWT read", self.m.pc, self.m.image.symbolize(self.m.pc), f"0x{0xE0001000 + off:08x}")

    def write(self, off, size, value):
        if off == 0x000:
            v = self.cyccnt()
            self.ctrl = value & 0x1
            self._update(v)
        elif off == 0x004:
            self._update(value)
        elif off == 0xFB0:
            pass
        else:
            raise Stop("unmodelled DWT write", self.m.pc, self.m.image.symbolize(self.m.pc),
                       f"0x{0xE0001000 + off:08x} <- 0x{value:x}")
