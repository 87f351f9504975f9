"""The emulated Cortex-M4F: memory map, time base, event queue, NVIC/SysTick exception model.

Unicorn (QEMU's ARMv7-M decoder) executes the instructions; it has no NVIC, SysTick or
peripherals, so this module supplies them:

- Memory (RM0090 section 2.3, table 1 / DS9405 figure 19): 1 MB flash at 0x08000000
  (read/execute only: a store is a fault), 192 KB SRAM at 0x20000000, 64 KB CCM at
  0x10000000. Peripheral pages are MMIO-mapped to register models (one callback per access,
  only for those pages); any access that no model covers stops the run with its address,
  the PC and the function it is in -- nothing reads as a silent zero.
- Time: one instruction is one HCLK cycle (CPI 1, no wait states or bus stalls modelled);
  cycles are converted to picoseconds at the HCLK the RCC registers give at that moment.
  Instructions are counted per translated block by a small native hook (no per-instruction
  Python hook), which also stops emulation when the next event is due.
- WFI (ARMv7-M ARM B1.5.18): the core stops; time skips to the next event (SysTick,
  timer, UART byte, I2C completion, watchdog) -- a sleep costs no emulated instructions.
- Exceptions (ARMv7-M ARM B1.5.6-B1.5.8): entry pushes the frame on the main stack
  (8-byte aligned, xPSR bit 9 records the realignment), loads LR with EXC_RETURN and jumps to
  the vector at VTOR; the return is caught when the core fetches from 0xFFFFFFxx (the system
  region is execute-never, so Unicorn raises an exception there) and the frame is popped.
  FP context: once CPACR grants CP10/CP11 the extended frame (S0-S15, FPSCR; 0x68 bytes,
  EXC_RETURN 0xFFFFFFE9) is pushed and popped in full -- the stack use of lazy stacking with
  CONTROL.FPCA = 1, with the registers written eagerly (as with FPCCR.LSPEN = 0).
  Priorities: NVIC_IPR / SHPR3 bits 7:4 (16 levels), preemption strictly by priority,
  PRIMASK and BASEPRI honoured (checked at every stop; a masked pending interrupt makes the
  next stop come within 64 instructions). QEMU's own view stays Thread mode (IPSR reads 0).
"""
from __future__ import annotations

import ctypes
import heapq
import struct

from .elf import Image, VBoardError
from .native import Counter, RegBatch, hook_lib

FLASH = (0x08000000, 1024 * 1024)
#: flash sectors 10 and 11 (RM0090 3.3, table 6: 128 KB each): the parameter log, served by the FLASH
#: interface model (clock.py ParamFlash) as MMIO, so that programming and erasing are modelled
PARAM = (0x080C0000, 256 * 1024)
SRAM = (0x20000000, 192 * 1024)
CCM = (0x10000000, 64 * 1024)
PS = 10**12

class Stop(Exception):
    """The run stopped: a fault, an unmodelled access, or a check that failed."""

    def __init__(self, kind: str, pc: int, where: str, detail: str = ""):
        self.kind, self.pc, self.where, self.detail = kind, pc, where, detail
        super().__init__(f"{kind} at pc 0x{pc:08x} ({where}){': ' + detail if detail else ''}")


class Event:
    __slots__ = ("t", "fn", "cancelled")

    def __init__(self, t, fn):
        self.t, self.fn, self.cancelled = t, fn, False

    def cancel(self):
        self.cancelled = True


class Machine:
    """Core + memory + time + event queue; peripherals attach with map_periph()."""

    EXC_SYSTICK = 15

    def __init__(self, image: Image, flash_bytes: int = FLASH[1], param=PARAM):
        """flash_bytes: the part's flash (1 or 2 MB, or 512 KB) from 0x08000000; param: (base, size) of the
        parameter log's sectors, served by a model (map_periph), or None."""
        import unicorn
        from unicorn import arm_const as A
        from unicorn.unicorn_py3.unicorn import uclib

        self.U, self.A, self.image = unicorn, A, image
        uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
        flash_end = FLASH[0] + flash_bytes
        self.param = param
        code_end = param[0] if param else flash_end
        rx = unicorn.UC_PROT_READ | unicorn.UC_PROT_EXEC
        uc.mem_map(FLASH[0], code_end - FLASH[0], rx)
        if param and param[0] + param[1] < flash_end:           # erased flash after the log (a 2 MB part)
            uc.mem_map(param[0] + param[1], flash_end - param[0] - param[1], rx)
            uc.mem_write(param[0] + param[1], b"\xff" * (flash_end - param[0] - param[1]))
        uc.mem_map(SRAM[0], SRAM[1])
        uc.mem_map(CCM[0], CCM[1], unicorn.UC_PROT_READ | unicorn.UC_PROT_WRITE)
        flash = bytearray(b"\xff" * FLASH[1])
        img_end = min(code_end, FLASH[0] + FLASH[1])
        for paddr, data in image.segments:
            if not (FLASH[0] <= paddr and paddr + len(data) <= min(flash_end, FLASH[0] + FLASH[1])):
                raise VBoardError(f"{image.path.name}: a load segment at 0x{paddr:08x} is outside the flash")
            if paddr + len(data) > img_end:
                raise VBoardError(f"{image.path.name}: a load segment at 0x{paddr:08x} reaches into the parameter "
                                  f"sectors at 0x{img_end:08x} (firmware_stm32/ld/stm32f429_memory.ld keeps them free)")
            flash[paddr - FLASH[0]: paddr - FLASH[0] + len(data)] = data
        self.flash = bytes(flash)
        uc.mem_write(FLASH[0], self.flash[:img_end - FLASH[0]])
        if code_end > img_end:
            uc.mem_write(img_end, b"\xff" * (code_end - img_end))
        self.uc = uc
        self._pages: dict[int, list] = {}
        self.mmio_last, self.mmio_repeat = None, 0   # consecutive reads of one address (poll loops)
        self.periphs: list = []
        self.fault: Stop | None = None
        self.wfi_addrs = self._find_wfi()
        # time
        self.skipped = 0
        self.cyc0 = 0
        # cycles per instruction: `cpi` (1 unless a test asks for more: silicon's average is above 1),
        # plus the flash wait states while the ART instruction cache is off (FlashIface sets `ws`)
        self.cpi = 1
        self.ws = 0
        self._cpi_eff = 1
        self._cyc_base = 0               # cycles of the instructions counted before the last CPI change
        self._cnt_base = 0
        self.base_ps = 0
        self.hclk = 16_000_000
        self.events: list = []
        self._seq = 0
        # exceptions
        self.pending: set[int] = set()
        self.active: list = []             # (exception number, frame info)
        self.sleeping = False
        self.exceptions_taken = 0
        self.resets = 0
        self.on_reset = []
        self._reset_req = None
        self._halt = False               # request_halt(): run_until returns at the next stop
        self.debug_access = False        # a debugger's bus read in progress (VirtualBoard.peek)
        self._stall_until = None         # ps: the core fetches nothing until then (a flash operation)
        self.reset_log: list = []          # (t_ps, cause)
        self.stalls: list = []             # (t_from_ps, t_to_ps) of core stalls (flash operations)
        self._wfi_hit = False
        self._held_pc, self._held_n = None, 64   # run_until: the allowance while an interrupt is held by a mask
        # counter
        self._lib = hook_lib()
        self._img = ctypes.create_string_buffer(self.flash, len(self.flash))
        self.counter = Counter(0, 1, ctypes.cast(self._img, ctypes.c_void_p), FLASH[0], len(self.flash),
                               ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value)
        hh = ctypes.c_size_t()
        err = uclib.uc_hook_add(uc._uch, ctypes.byref(hh), unicorn.UC_HOOK_BLOCK,
                                                ctypes.cast(self._lib.vb_block_hook, ctypes.c_void_p),
                                                ctypes.c_void_p(ctypes.addressof(self.counter)), 1, 0)
        if err != 0:
            raise VBoardError(f"uc_hook_add of the instruction counter failed ({err})")
        uc.hook_add(unicorn.UC_HOOK_MEM_UNMAPPED | unicorn.UC_HOOK_MEM_PROT, self._on_bad_access)
        core = [A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3, A.UC_ARM_REG_R12,
                A.UC_ARM_REG_LR, A.UC_ARM_REG_PC, A.UC_ARM_REG_XPSR]
        fp = [getattr(A, f"UC_ARM_REG_S{i}") for i in range(16)] + [A.UC_ARM_REG_FPSCR]
        self._rd_frame = RegBatch(uclib, uc._uch, core + [A.UC_ARM_REG_SP] + fp)
        self._wr_enter = RegBatch(uclib, uc._uch, [A.UC_ARM_REG_SP, A.UC_ARM_REG_LR, A.UC_ARM_REG_XPSR,
                                                   A.UC_ARM_REG_PC])
        self._wr_ret = RegBatch(uclib, uc._uch, core[:6] + fp + [A.UC_ARM_REG_SP, A.UC_ARM_REG_XPSR,
                                                                 A.UC_ARM_REG_PC])
        self._wr_ret_basic = RegBatch(uclib, uc._uch, core[:6] + [A.UC_ARM_REG_SP, A.UC_ARM_REG_XPSR,
                                                                  A.UC_ARM_REG_PC])
        self._rd_mask = RegBatch(uclib, uc._uch, [A.UC_ARM_REG_PRIMASK, A.UC_ARM_REG_BASEPRI])
        for a in self.wfi_addrs:
            self.add_code_hook(a, self._on_wfi)

    def add_code_hook(self, addr: int, fn) -> None:
        """Call fn() before the instruction at addr executes (a hook on that one address only)."""
        self.uc.hook_add(self.U.UC_HOOK_CODE, lambda uc, a, s, u: fn(), None, addr & ~1, addr & ~1)

    def _on_wfi(self) -> None:
        self._wfi_hit = True

    # ---- memory map -------------------------------------------------------------------------
    def map_periph(self, base: int, size: int, model) -> None:
        """Attach `model` (read(off, size) / write(off, size, value)) to [base, base + size)."""
        page = base & ~0xFFF
        if page not in self._pages:
            self._pages[page] = [None] * 4
            self.uc.mmio_map(page, 0x1000, self._mk_read(page), None, self._mk_write(page), None)
        for k in range((base - page) >> 10, (base - page + size) >> 10):
            self._pages[page][k] = (model, (base - page) & ~0x3FF if size < 0x1000 else 0)
        if model not in self.periphs:
            self.periphs.append(model)

    def _mk_read(self, page):
        table = self._pages[page]

        def rd(uc, off, size, _u):
            a = page + off
            if a == self.mmio_last:
                self.mmio_repeat += 1
            else:
                self.mmio_last, self.mmio_repeat = a, 0
            ent = table[off >> 10]
            if ent is None:
                self.stop("unmodelled read", f"0x{page + off:08x}")
                return 0
            m, o = ent[0], off - ent[1]
            try:
                return m.read(o, size) & ((1 << (8 * size)) - 1)
            except Stop as s:
                self._stop_exc(s)
                return 0
        return rd

    def _mk_write(self, page):
        table = self._pages[page]

        def wr(uc, off, size, value, _u):
            self.mmio_last = None
            ent = table[off >> 10]
            if ent is None:
                self.stop("unmodelled write", f"0x{page + off:08x} <- 0x{value:x}")
                return
            m, o = ent[0], off - ent[1]
            try:
                m.write(o, size, value)
            except Stop as s:
                self._stop_exc(s)
        return wr

    def _on_bad_access(self, uc, access, address, size, value, _u):
        U = self.U
        kind = {U.UC_MEM_READ_UNMAPPED: "read of unmapped", U.UC_MEM_WRITE_UNMAPPED: "write to unmapped",
                U.UC_MEM_FETCH_UNMAPPED: "fetch from unmapped", U.UC_MEM_WRITE_PROT: "write to read-only",
                U.UC_MEM_FETCH_PROT: "fetch from non-executable"}.get(access, f"bad access {access}")
        if access == U.UC_MEM_FETCH_UNMAPPED and address >= 0xFFFFFF00:
            return False                                   # EXC_RETURN: handled by run()
        self.stop(kind, f"0x{address:08x} ({size} B)")
        return False

    def stop(self, kind: str, detail: str = "") -> None:
        pc = self.pc
        self._stop_exc(Stop(kind, pc, self.image.symbolize(pc), detail))

    def _stop_exc(self, s: Stop) -> None:
        if self.fault is None:
            self.fault = s
        self.uc.emu_stop()

    @property
    def pc(self) -> int:
        return self.uc.reg_read(self.A.UC_ARM_REG_PC)

    def read_u32(self, addr: int) -> int:
        return struct.unpack("<I", self.uc.mem_read(addr, 4))[0]

    def read_i32(self, addr: int) -> int:
        return struct.unpack("<i", self.uc.mem_read(addr, 4))[0]

    def write_u32(self, addr: int, v: int) -> None:
        self.uc.mem_write(addr, struct.pack("<I", v & 0xFFFFFFFF))

    def _find_wfi(self) -> set:
        out = set()
        for start, size, _name in self.image.funcs:
            off, end = start - FLASH[0], start - FLASH[0] + size
            i = off
            while 0 <= i < end - 1 and end <= len(self.flash):
                hw = self.flash[i] | self.flash[i + 1] << 8
                if hw == 0xBF30:
                    out.add(FLASH[0] + i)
                i += 4 if (self.flash[i + 1] >> 3) >= 0x1D else 2
        return out

    # ---- time --------------------------------------------------------------------------------
    @property
    def cycles(self) -> int:
        return self._cyc_base + (self.counter.count - self._cnt_base) * self._cpi_eff + self.skipped

    def set_cpi(self, cpi: int | None = None, ws: int | None = None) -> None:
        """Cycles per instruction: `cpi` (the core's average), `ws` flash wait states added to every
        instruction while the ART cache is off (RM0090 3.5.2: with ICEN and PRFTEN the fetches from
        flash hit the cache and the prefetch buffer; this model takes them as hits)."""
        if cpi is not None:
            if int(cpi) != cpi or not 1 <= cpi <= 16:
                raise VBoardError(f"cpi: a whole number of cycles per instruction, 1..16 (got {cpi})")
            self.cpi = int(cpi)
        if ws is not None:
            self.ws = int(ws)
        eff = self.cpi + self.ws
        if eff != self._cpi_eff:
            cyc = self.cycles
            self._cnt_base, self._cyc_base = self.counter.count, cyc - self.skipped
            self._cpi_eff = eff

    def _instr(self, n_cycles: int) -> int:
        """Instructions that take at least n_cycles (the counter's limit is in instructions)."""
        return -(-n_cycles // self._cpi_eff)

    @property
    def instructions(self) -> int:
        return self.counter.count

    def now_ps(self) -> int:
        cyc = self._cyc_base + (self.counter.count - self._cnt_base) * self._cpi_eff + self.skipped
        return self.base_ps + (cyc - self.cyc0) * PS // self.hclk

    def now_us(self) -> float:
        return self.now_ps() / 1e6

    def set_hclk(self, hz: int) -> None:
        if hz != self.hclk:
            self.base_ps = self.now_ps()
            self.cyc0 = self.cycles
            self.hclk = int(hz)

    def cycles_until(self, t_ps: int) -> int:
        """HCLK cycles from now until t_ps (>= 0, rounded up)."""
        d = t_ps - self.now_ps()
        return 0 if d <= 0 else -(-d * self.hclk // PS)

    def skip_to(self, t_ps: int) -> None:
        """Let time pass without instructions (sleep, or a poll loop that can see no change)."""
        n = self.cycles_until(t_ps)
        if n > 0:
            self.skipped += n
            self.counter.limit = min(self.counter.limit, self.counter.count)  # re-plan at the next block

    def at(self, t_ps: int, fn) -> Event:
        ev = Event(int(t_ps), fn)
        self._seq += 1
        heapq.heappush(self.events, (ev.t, self._seq, ev))
        if self.events[0][2] is ev:
            self.counter.limit = min(self.counter.limit, self.counter.count + max(1, self._instr(self.cycles_until(ev.t))))
        return ev

    def after_us(self, us: float, fn) -> Event:
        return self.at(self.now_ps() + int(us * 1e6), fn)

    def next_event_t(self):
        return self._next_event_t()

    def _next_event_t(self):
        while self.events and self.events[0][2].cancelled:
            heapq.heappop(self.events)
        return self.events[0][0] if self.events else None

    def _dispatch_due(self) -> None:
        while True:
            t = self._next_event_t()
            if t is None or t > self.now_ps():
                return
            _, _, ev = heapq.heappop(self.events)
            ev.fn()

    # ---- interrupts --------------------------------------------------------------------------
    def set_pending(self, exc: int) -> None:
        self.pending.add(exc)
        self.sleeping = False
        self.counter.limit = min(self.counter.limit, self.counter.count)

    def _best_pending(self):
        nvic = self.nvic
        best = None
        for exc in self.pending:
            if exc >= 16 and not nvic.enabled(exc - 16):
                continue
            key = (nvic.priority(exc), exc)
            if best is None or key < best:
                best = key
        return best

    def _exec_priority(self) -> int:
        p = 256
        for exc, _f in self.active:
            p = min(p, self.nvic.priority(exc))
        primask, bp = self._rd_mask.read()
        bp &= 0xF0
        if primask & 1:
            p = min(p, 0)
        if bp:
            p = min(p, bp >> 4)
        return p

    def _take_exception(self) -> bool:
        """Enter the most urgent pending exception if it may preempt; True if one was taken or is held."""
        best = self._best_pending()
        if best is None:
            return False
        prio, exc = best
        if prio >= self._exec_priority():
            return True                               # pending but masked
        self.pending.discard(exc)
        self._enter(exc)
        return False

    def _enter(self, exc: int) -> None:
        self.mmio_last = None
        v = self._rd_frame.read()
        regs, sp, fp = v[:8], v[8], v[9:]
        ext = self.scb.fpu_enabled()
        size = 0x68 if ext else 0x20
        xpsr = regs[7] & 0xFFFFFDFF
        if (sp - size) & 4:
            sp -= 4
            xpsr |= 1 << 9
        sp -= size
        regs[7] = xpsr
        words = regs + fp + [0] if ext else regs
        scb = self.scb
        if scb.mpu_blocks(sp, sp + size, exc):
            # stacking into a no-access MPU region (ARMv7-M B1.5.15): MSTKERR, no frame written,
            # the exception stays pending and MemManage is entered (HardFault if it is disabled;
            # HardFault stacks with the MPU off when HFNMIENA = 0)
            scb.cfsr |= 1 << 4
            if exc != 4:
                self.pending.add(exc)
                exc = 4 if scb.shcsr & (1 << 16) else 3
            if exc == 3:
                scb.hfsr |= 1 << 30
                self.uc.mem_write(sp, struct.pack(f"<{len(words)}I", *words))
        else:
            self.uc.mem_write(sp, struct.pack(f"<{len(words)}I", *words))
        exc_ret = (0xFFFFFFE0 if ext else 0xFFFFFFF0) | (0x1 if self.active else 0x9)
        self.active.append((exc, exc_ret))
        vector = self.read_u32(self.scb.vtor + 4 * exc)
        self._wr_enter.write([sp, exc_ret, (xpsr & 0xF80F0000 & ~0x0600FC00) | 0x01000000, vector | 1])
        self.exceptions_taken += 1
        if (vector & ~1) == self.image.symbols.get("Default_Handler", (-1, 0))[0] & ~1:
            self.fault = Stop("unexpected exception", vector, "Default_Handler", f"exception {exc}")

    def _return(self, exc_ret: int) -> None:
        if not self.active or self.active[-1][1] != exc_ret:
            raise Stop("bad exception return", exc_ret, "?", f"EXC_RETURN 0x{exc_ret:08x}")
        self.active.pop()
        sp = self.uc.reg_read(self.A.UC_ARM_REG_SP)
        ext = not (exc_ret & 0x10)
        n = 26 if ext else 8
        w = struct.unpack(f"<{n}I", self.uc.mem_read(sp, 4 * n))
        sp += 4 * n + (4 if w[7] & (1 << 9) else 0)
        tail = [sp, w[7] & ~(1 << 9), w[6] | 1]
        if ext:
            self._wr_ret.write(list(w[:6]) + list(w[8:25]) + tail)
        else:
            self._wr_ret_basic.write(list(w[:6]) + tail)

    # ---- reset and run -----------------------------------------------------------------------
    def reset(self, cause: str = "power-on") -> None:
        """Core and peripheral reset (RM0090 section 6.1.2): registers to reset values, SP/PC from the table."""
        A, uc = self.A, self.uc
        self.base_ps = self.now_ps()
        self.cyc0 = self.cycles
        self.hclk = 16_000_000
        for ev in [e[2] for e in self.events]:
            ev.cancel()
        self.pending.clear()
        self.active.clear()
        self.sleeping = False
        self._stall_until = None
        for p in self.periphs:
            if hasattr(p, "pre_reset"):
                p.pre_reset()
        for p in self.periphs:
            if hasattr(p, "reset"):
                p.reset(cause)
        for fn in self.on_reset:
            fn(cause)
        uc.reg_write(A.UC_ARM_REG_PRIMASK, 0)
        uc.reg_write(A.UC_ARM_REG_BASEPRI, 0)
        uc.reg_write(A.UC_ARM_REG_CONTROL, 0)
        uc.reg_write(A.UC_ARM_REG_SP, self.read_u32(FLASH[0]))
        uc.reg_write(A.UC_ARM_REG_LR, 0xFFFFFFFF)
        uc.reg_write(A.UC_ARM_REG_XPSR, 0x01000000)
        uc.reg_write(A.UC_ARM_REG_PC, self.read_u32(FLASH[0] + 4) | 1)
        if cause != "power-on":
            self.resets += 1
        self.counter.limit = self.counter.count

    def stall_until(self, t_ps: int) -> None:
        """The core stalls until t_ps (an instruction fetch from a flash bank that is being written): no
        instruction and no exception entry (its vector fetch stalls too); time and the peripherals go on."""
        self._stall_until = max(self._stall_until or 0, int(t_ps))
        self.stalls.append((self.now_ps(), int(t_ps)))
        # at the end of this translated block (a few instructions at most): uc.emu_stop() inside an MMIO
        # write makes Unicorn execute the store again when it resumes
        self.counter.limit = min(self.counter.limit, self.counter.count)

    def request_halt(self) -> None:
        """The core halts (a debugger's breakpoint): run_until returns at the next stop, with time where it is."""
        self._halt = True
        self.uc.emu_stop()
        self.counter.limit = min(self.counter.limit, self.counter.count)

    def request_reset(self, cause: str) -> None:
        """A reset from a peripheral (watchdog) or SYSRESETREQ: taken at the next stop."""
        self._reset_req = cause
        self.uc.emu_stop()
        self.counter.limit = min(self.counter.limit, self.counter.count)

    def run_until(self, t_end_ps: int) -> None:
        """Execute until emulated time t_end_ps; raises Stop on a fault."""
        U, A, uc = self.U, self.A, self.uc
        while True:
            self._dispatch_due()
            if self._reset_req:
                cause, self._reset_req = self._reset_req, None
                self.reset_log.append((self.now_ps(), cause))
                self.reset(cause)
                continue
            if self.fault:
                raise self.fault
            if self._halt:
                self._halt = False
                return
            if self._stall_until is not None:
                now = self.now_ps()
                if now < self._stall_until:
                    t_next = self._next_event_t()
                    self.skip_to(min(x for x in (t_next, self._stall_until, t_end_ps) if x is not None))
                    if self.now_ps() >= t_end_ps:
                        return
                    continue
                self._stall_until = None
            held = self._take_exception()
            if self.fault:
                raise self.fault
            now = self.now_ps()
            if now >= t_end_ps:
                return
            t_next = self._next_event_t()
            t_next = t_end_ps if t_next is None else min(t_next, t_end_ps)
            if self.sleeping:
                if self._best_pending() is not None:
                    self.sleeping = False              # WFI wakes on a pending interrupt, masked or not
                else:
                    self.skip_to(t_next)
                    continue
            n = max(1, self._instr(self.cycles_until(t_next)))
            if held:
                # a masked pending interrupt: stop again soon to see the mask lifted. The counter stops at a
                # block's entry when the block would reach the limit, so a block longer than the allowance
                # would never run (a livelock: seen with interrupts off around a long straight-line step);
                # the allowance doubles while the pc has not moved
                self._held_n = 64 if self.pc != self._held_pc else min(2 * self._held_n, 1024)   # QEMU: <= 512 per block
                self._held_pc = self.pc
                n = min(n, self._held_n)
            self.counter.limit = self.counter.count + n
            self._wfi_hit = False
            try:
                uc.emu_start(self.pc | 1, 0)
            except U.UcError as e:
                pc = self.pc
                if self.fault:
                    raise self.fault from None
                if pc >= 0xFFFFFF00:
                    self._return(pc | 1)
                    continue
                raise Stop("CPU exception", pc, self.image.symbolize(pc), str(e)) from None
            if self.fault:
                raise self.fault
            if self._reset_req:
                continue
            if self._halt:
                self._halt = False
                return
            if self._wfi_hit and (self.pc - 2) in self.wfi_addrs:
                self.sleeping = True
                self.mmio_last = None
