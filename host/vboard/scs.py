"""System control space of the Cortex-M4 (ARMv7-M ARM B3.2-B3.5; PM0214 section 4): SysTick, NVIC, SCB,
the MPU, and the STM32 DBGMCU (RM0090 section 38.16).

MPU (ARMv7-M ARM B3.5; PM0214 4.5): the regions are kept as written; while MPU_CTRL.ENABLE is set,
each enabled region with AP = 000 (no access) is watched by a memory hook on its address range:
a data access there sets CFSR.DACCVIOL/MMARVALID and MMFAR and raises MemManage (or HardFault,
FORCED, when MemManage is disabled or cannot preempt), stopping the instruction stream at once.
Exception entry that would stack into such a region sets MSTKERR, writes no frame and enters
MemManage instead (B1.5.15, derived exceptions on entry). With HFNMIENA = 0 HardFault and NMI
run with the MPU off. Other attributes (cacheability, sub-regions, execute-never, unprivileged
access) are not modelled.

Registers the firmware does not use are not modelled: an access to them stops the run.
"""
from __future__ import annotations

from .core import PS, Stop


def _w(old: int, off: int, size: int, value: int) -> tuple[int, int]:
    """(word offset, merged word) for a sub-word write."""
    sh = 8 * (off & 3)
    mask = ((1 << (8 * size)) - 1) << sh
    return off & ~3, (old & ~mask) | ((value << sh) & mask)


class SCS:
    """0xE000E000-0xE000EFFF: SysTick (0x010), NVIC (0x100-0x4EF), SCB (0xD00-0xD8F), FPU (0xF34-0xF3B)."""

    N_IRQ = 91

    def __init__(self, m):
        self.m = m
        m.nvic, m.scb = self, self
        self.dwt = None                      # the DWT model (dwt.py), told when TRCENA changes
        self.reset("power-on")

    def reset(self, cause):
        self.iser = [0, 0, 0]
        self.ipr = bytearray(self.N_IRQ)
        self.shpr = bytearray(12)            # SHPR1..3: exceptions 4..15
        self.vtor = 0
        self.cpacr = 0
        self.aircr = 0xFA050000
        self.scr = 0
        self.ccr = 0x200                     # STKALIGN = 1 (reset value on r0p1 M4)
        self.fpccr = 0xC0000000              # ASPEN, LSPEN
        self.shcsr = self.cfsr = self.hfsr = self.mmfar = 0
        self.mpu_ctrl = self.mpu_rnr = 0
        self.mpu_rbar = [0] * 8
        self.mpu_rasr = [0] * 8
        self._mpu_apply()
        if cause == "power-on" or not hasattr(self, "demcr"):
            self.demcr = 0                   # DEMCR (0xDFC): TRCENA (bit 24) enables the DWT (dwt.py); in the
                                             # debug reset domain: a system reset keeps it (ARMv7-M C1.6.5)
        # SysTick
        self.st_csr = 0
        self.st_rvr = 0
        self.st_t0 = 0                       # ps when the counter was last reloaded from RVR
        self.st_ev = None
        self.countflag = 0

    # -- NVIC helpers used by the core --------------------------------------------------------
    def enabled(self, irq: int) -> bool:
        return bool(self.iser[irq >> 5] >> (irq & 31) & 1)

    def priority(self, exc: int) -> int:
        if exc >= 16:
            return self.ipr[exc - 16] >> 4
        if exc >= 4:
            return self.shpr[exc - 4] >> 4
        return -1 if exc == 3 else -2

    # -- MPU -----------------------------------------------------------------------------------
    def no_access_regions(self):
        if not self.mpu_ctrl & 1:
            return []
        out = []
        for rbar, rasr in zip(self.mpu_rbar, self.mpu_rasr):
            if rasr & 1 and ((rasr >> 24) & 7) == 0:
                size = 1 << (((rasr >> 1) & 0x1F) + 1)
                base = rbar & ~0x1F & ~(size - 1)
                out.append((base, base + size))
        return out

    def _mpu_off_in(self, exc) -> bool:
        return exc in (2, 3) and not self.mpu_ctrl & 2         # HFNMIENA = 0

    def mpu_blocks(self, lo: int, hi: int, exc: int) -> bool:
        """True if [lo, hi) touches a no-access region for code running in exception exc (0: Thread)."""
        if self._mpu_off_in(exc):
            return False
        return any(lo < b and a < hi for a, b in self.no_access_regions())

    def _mpu_apply(self):
        m = self.m
        for h in getattr(self, "_mpu_hooks", []):
            m.uc.hook_del(h)
        self._mpu_hooks = []
        U = m.U
        for a, b in self.no_access_regions():
            self._mpu_hooks.append(m.uc.hook_add(U.UC_HOOK_MEM_READ | U.UC_HOOK_MEM_WRITE, self._mpu_hit, None, a, b - 1))

    def _mpu_hit(self, uc, access, address, size, value, _u):
        m = self.m
        cur = m.active[-1][0] if m.active else 0
        if self._mpu_off_in(cur) or 4 in m.pending or 3 in m.pending:
            return
        self.cfsr |= (1 << 1) | (1 << 7)                      # DACCVIOL, MMARVALID
        self.mmfar = address
        self.mpu_faults = getattr(self, "mpu_faults", []) + [(m.now_ps(), address, m.pc)]
        if self.shcsr & (1 << 16) and self.priority(4) < m._exec_priority():
            m.set_pending(4)
        else:
            self.hfsr |= 1 << 30                              # FORCED
            m.set_pending(3)
        uc.emu_stop()

    def fpu_enabled(self) -> bool:
        return (self.cpacr >> 20) & 0xF == 0xF

    # -- SysTick (ARMv7-M ARM B3.3): counts HCLK (CLKSOURCE = 1) from RVR down to 0 -------------
    def _st_period_ps(self):
        return (self.st_rvr + 1) * PS // self.m.hclk

    def _st_arm(self):
        if self.st_ev:
            self.st_ev.cancel()
            self.st_ev = None
        if self.st_csr & 1 and self.st_rvr:
            if not self.st_csr & 4:
                raise Stop("SysTick on the external reference clock is not modelled", self.m.pc, "SYST_CSR")
            self.st_ev = self.m.at(self.st_t0 + self._st_period_ps(), self._st_wrap)

    def _st_wrap(self):
        self.countflag = 1
        self.st_t0 = self.st_ev.t
        self.st_ev = self.m.at(self.st_t0 + self._st_period_ps(), self._st_wrap)
        if self.st_csr & 2:
            self.m.set_pending(15)

    def _st_cvr(self):
        if not (self.st_csr & 1) or not self.st_rvr:
            return 0
        el = (self.m.now_ps() - self.st_t0) * self.m.hclk // PS
        return (self.st_rvr - el) % (self.st_rvr + 1)

    # -- registers ----------------------------------------------------------------------------
    def read(self, off, size):
        if 0x400 <= off < 0x400 + self.N_IRQ:
            return int.from_bytes(self.ipr[off - 0x400: off - 0x400 + size].ljust(size, b"\0"), "little")
        if 0xD18 <= off < 0xD24:
            return int.from_bytes(self.shpr[off - 0xD18: off - 0xD18 + size], "little")
        word = off & ~3
        v = self._read32(word)
        return v >> (8 * (off & 3))

    def _read32(self, off):
        if off == 0x010:
            v = self.st_csr | (self.countflag << 16)
            self.countflag = 0
            return v
        if off == 0x014:
            return self.st_rvr
        if off == 0x018:
            return self._st_cvr()
        if off == 0x01C:
            return 0x40000000 | (self.m.hclk // 8 // 100 - 1)   # CALIB: NOREF, TENMS
        if 0x100 <= off < 0x10C or 0x180 <= off < 0x18C:
            return self.iser[(off & 0x7F) >> 2]
        if 0x200 <= off < 0x20C or 0x280 <= off < 0x28C:
            n = (off & 0x7F) >> 2
            return sum(1 << (i - 16 - 32 * n) for i in self.m.pending if 16 + 32 * n <= i < 48 + 32 * n)
        if off == 0xD00:
            return 0x410FC241                                  # CPUID: Cortex-M4 r0p1
        if off == 0xD08:
            return self.vtor
        if off == 0xD0C:
            return (self.aircr & 0xFFFF) | 0xFA050000
        if off == 0xD10:
            return self.scr
        if off == 0xD14:
            return self.ccr
        if off == 0xD88:
            return self.cpacr
        if off == 0xD24:
            return self.shcsr
        if off == 0xD28:
            return self.cfsr
        if off == 0xD2C:
            return self.hfsr
        if off == 0xD34:
            return self.mmfar
        if off == 0xD90:
            return 8 << 8                                      # MPU_TYPE: 8 data regions
        if off == 0xD94:
            return self.mpu_ctrl
        if off == 0xD98:
            return self.mpu_rnr
        if off == 0xD9C:
            return (self.mpu_rbar[self.mpu_rnr] & ~0x1F) | self.mpu_rnr
        if off == 0xDA0:
            return self.mpu_rasr[self.mpu_rnr]
        if off == 0xF34:
            return self.fpccr
        if off == 0xDFC:
            return self.demcr
        raise Stop("unmodelled SCS read", self.m.pc, self.m.image.symbolize(self.m.pc), f"0x{0xE000E000 + off:08x}")

    def write(self, off, size, value):
        m = self.m
        if 0x400 <= off < 0x400 + self.N_IRQ:
            for i in range(size):
                if off - 0x400 + i < self.N_IRQ:
                    self.ipr[off - 0x400 + i] = (value >> (8 * i)) & 0xF0
            return
        if 0xD18 <= off < 0xD24:
            for i in range(size):
                self.shpr[off - 0xD18 + i] = (value >> (8 * i)) & 0xF0
            return
        if size != 4:
            raise Stop("sub-word write to a word register", m.pc, m.image.symbolize(m.pc), f"0x{0xE000E000 + off:08x}")
        if off == 0x010:
            self.st_csr = value & 0x7
            self.st_t0 = m.now_ps()
            self._st_arm()
        elif off == 0x014:
            self.st_rvr = value & 0xFFFFFF
        elif off == 0x018:                                    # any write clears the counter (reload next)
            self.countflag = 0
            self.st_t0 = m.now_ps()
            self._st_arm()
        elif 0x100 <= off < 0x10C:
            self.iser[(off - 0x100) >> 2] |= value
            m.counter.limit = min(m.counter.limit, m.counter.count)
        elif 0x180 <= off < 0x18C:
            self.iser[(off - 0x180) >> 2] &= ~value
        elif 0x200 <= off < 0x20C:
            for b in range(32):
                if value >> b & 1:
                    m.set_pending(16 + 32 * ((off - 0x200) >> 2) + b)
        elif 0x280 <= off < 0x28C:
            for b in range(32):
                if value >> b & 1:
                    m.pending.discard(16 + 32 * ((off - 0x280) >> 2) + b)
        elif off == 0xD08:
            self.vtor = value & 0xFFFFFE00
        elif off == 0xD0C:
            if value >> 16 != 0x05FA:
                return                                         # writes without VECTKEY are ignored
            if value & 0x4:                                    # SYSRESETREQ
                m.request_reset("software")
            self.aircr = value & 0x700
        elif off == 0xD10:
            self.scr = value & 0x16
        elif off == 0xD14:
            self.ccr = value & 0x31B
        elif off == 0xD88:
            self.cpacr = value & 0x00F00000
        elif off == 0xD24:
            self.shcsr = value & 0x0007FFFF
        elif off == 0xD28:
            self.cfsr &= ~value                                # write 1 to clear
        elif off == 0xD2C:
            self.hfsr &= ~value
        elif off == 0xD34:
            self.mmfar = value
        elif off == 0xD94:
            self.mpu_ctrl = value & 7
            self._mpu_apply()
        elif off == 0xD98:
            self.mpu_rnr = value & 7
        elif off == 0xD9C:
            if value & 0x10:                                   # VALID: REGION field selects the region
                self.mpu_rnr = value & 7
            self.mpu_rbar[self.mpu_rnr] = value & ~0x1F
            self._mpu_apply()
        elif off == 0xDA0:
            self.mpu_rasr[self.mpu_rnr] = value
            self._mpu_apply()
        elif off == 0xF34:
            self.fpccr = value & 0xC0000001
        elif off == 0xDFC:
            self.demcr = value & 0x010F07F1                    # TRCENA, the vector-catch and monitor bits
            if self.dwt is not None:
                self.dwt.enable_changed()
        else:
            raise Stop("unmodelled SCS write", m.pc, m.image.symbolize(m.pc), f"0x{0xE000E000 + off:08x} <- 0x{value:x}")


class DBGMCU:
    """0xE0042000: IDCODE (0x00), CR (0x04), APB1_FZ (0x08), APB2_FZ (0x0C) -- RM0090 section 38.16."""

    def __init__(self, m):
        self.m = m
        self.reset("power-on")

    def reset(self, cause):
        if cause == "power-on":
            self.regs = {0x0: 0x20036419, 0x4: 0, 0x8: 0, 0xC: 0}   # DEV_ID 0x419 (F42x/F43x), REV_ID 0x2003

    def read(self, off, size):
        if off in self.regs:
            return self.regs[off]
        raise Stop("unmodelled DBGMCU read", self.m.pc, self.m.image.symbolize(self.m.pc), f"+0x{off:x}")

    def write(self, off, size, value):
        if off in (0x4, 0x8, 0xC):
            self.regs[off] = value              # the freeze bits act in a debug halt (VirtualBoard.debug_halt)
            return
        raise Stop("unmodelled DBGMCU write", self.m.pc, self.m.image.symbolize(self.m.pc), f"+0x{off:x}")
