"""Register models of the reset and clock control (RCC), the flash interface (ACR, erase and program) and PWR (RM0090)."""

from __future__ import annotations

from pathlib import Path

from .core import Stop
from .elf import VBoardError
from .periph import Reg

HPRE = {8: 2, 9: 4, 10: 8, 11: 16, 12: 64, 13: 128, 14: 256, 15: 512}
PPRE = {4: 2, 5: 4, 6: 8, 7: 16}
# flash wait states needed at 2.7-3.6 V, RM0090 section 3.5.1 table 11: HCLK upper bound per WS
FLASH_WS_MAX_HZ = [30e6, 60e6, 90e6, 120e6, 150e6, 180e6, 210e6, 240e6]


class RCC(Reg):
    """RCC, RM0090 section 6.3: CR, PLLCFGR, CFGR, CIR, reset and enable registers, CSR.

    HSE (8 MHz crystal on the board) is ready 2 ms after HSEON (DS9405 section 6.3.8, tSU(HSE)
    typical), the PLL 100 µs after PLLON with its source ready (DS9405 section 6.3.10, tLOCK),
    the switch (SWS) follows SW at once if the source is ready. The clock tree is computed
    from the registers whenever they change; HCLK drives the core's time base."""

    name = "RCC"
    HSE_STARTUP_US = 2000.0
    PLL_LOCK_US = 100.0

    def __init__(self, m, hse_hz=8_000_000, lsi_hz=32_000, hsi_hz=16_000_000, hse_ok=True):
        super().__init__(m)
        self.hse_hz, self.lsi_hz = hse_hz, lsi_hz
        self.hsi_hz = int(hsi_hz)              # the HSI RC as this part runs (nominal 16 MHz, +-1 % at 25 C)
        self.hse_ok = hse_ok                   # False: no crystal / a dead one (HSERDY never comes)
        self.css_events = []                   # (t_ps, what) of clock security system events
        self.csr_flags = 0x0C000000            # power-on: PORRSTF | PINRSTF
        self.reset("power-on")

    def reset(self, cause):
        if cause == "watchdog":
            self.csr_flags |= 0x24000000       # IWDGRSTF | PINRSTF (internal resets pulse NRST)
        elif cause == "software":
            self.csr_flags |= 0x14000000       # SFTRSTF | PINRSTF
        self.regs = {0x00: 0x00000083, 0x04: 0x24003010, 0x08: 0, 0x0C: 0, 0x10: 0, 0x14: 0, 0x18: 0, 0x20: 0,
                     0x24: 0, 0x30: 0x00100000, 0x34: 0, 0x38: 0, 0x40: 0, 0x44: 0, 0x50: 0x7E6791FF,
                     0x54: 0xF1, 0x58: 0x36FEC9FF, 0x60: 0x00075F33, 0x64: 0x07FF, 0x70: 0, 0x74: 0}
        self.hse_rdy = self.pll_rdy = False
        self.cssf = False
        self.lsi_on = False
        self._ev = []
        self.m.set_hclk(self.hsi_hz)
        self.pwr = getattr(self, "pwr", None)
        self.flash = getattr(self, "flash", None)

    # -- clock tree -----------------------------------------------------------------------------
    def pll(self):
        c = self.regs[0x04]
        pllm, plln, pllp, pllq = c & 0x3F, (c >> 6) & 0x1FF, 2 * (((c >> 16) & 3) + 1), (c >> 24) & 0xF
        src = self.hse_hz if c & (1 << 22) else self.hsi_hz
        return src, pllm, plln, pllp, pllq

    def pll_out(self):
        src, pllm, plln, pllp, _ = self.pll()
        return 0 if pllm == 0 else src * plln // pllm // pllp

    def sysclk(self):
        sws = (self.regs[0x08] >> 2) & 3
        return {0: self.hsi_hz, 1: self.hse_hz, 2: self.pll_out()}.get(sws, self.hsi_hz)

    def tree(self) -> dict:
        cfgr = self.regs[0x08]
        sys = self.sysclk()
        hclk = sys // HPRE.get((cfgr >> 4) & 0xF, 1)
        d1, d2 = PPRE.get((cfgr >> 10) & 7, 1), PPRE.get((cfgr >> 13) & 7, 1)
        p1, p2 = hclk // d1, hclk // d2
        return {"sysclk_hz": sys, "hclk_hz": hclk, "pclk1_hz": p1, "pclk2_hz": p2,
                "tim_apb1_hz": p1 if d1 == 1 else 2 * p1, "tim_apb2_hz": p2 if d2 == 1 else 2 * p2}

    def _retree(self):
        t = self.tree()
        self.m.set_hclk(t["hclk_hz"])
        for tim in getattr(self, "timers", ()):
            tim.clock_changed(t["tim_apb1_hz"])

    def _check_switch(self):
        """Limits of RM0090 sections 3.5.1, 5.1.4 and 6.3.2 at the moment SYSCLK comes from the PLL."""
        src, pllm, plln, pllp, pllq = self.pll()
        vin = src / pllm if pllm else 0
        if not (0.95e6 <= vin <= 2.1e6):
            self.note(f"PLL input {vin / 1e6:.3f} MHz outside 0.95..2.1 MHz (RM0090 6.3.2, PLLM)")
        if not (50 <= plln <= 432) or not (100e6 <= vin * plln <= 432e6):
            self.note(f"PLLN {plln}: VCO {vin * plln / 1e6:.1f} MHz outside 100..432 MHz (RM0090 6.3.2)")
        t = self.tree()
        if t["hclk_hz"] > 168e6 and not (self.pwr and self.pwr.csr & (1 << 17)):
            self.note("HCLK above 168 MHz without over-drive (RM0090 5.1.4)")
        if t["hclk_hz"] > 180e6 or t["pclk1_hz"] > 45e6 or t["pclk2_hz"] > 90e6:
            self.note(f"clock above its maximum: HCLK {t['hclk_hz']}, PCLK1 {t['pclk1_hz']}, PCLK2 {t['pclk2_hz']}")
        if self.flash is not None:
            ws = self.flash.acr & 0xF
            if t["hclk_hz"] > FLASH_WS_MAX_HZ[min(ws, 7)]:
                self.note(f"flash latency {ws} WS too low for HCLK {t['hclk_hz']} Hz (RM0090 3.5.1 table 11)")

    # -- registers ------------------------------------------------------------------------------
    def read(self, off, size):
        if off not in self.regs:
            self.bad("read", off)
        v = self.regs[off]
        if off == 0x00:
            v = (v & ~((1 << 17) | (1 << 25))) | (self.hse_rdy << 17) | (self.pll_rdy << 25)
        elif off == 0x74:
            v = (v & 0x00FFFFFC) | self.csr_flags | (self.lsi_on << 0) | (self.lsi_on << 1)
        elif off == 0x0C:
            v = (v & 0x00003F00) | (self.cssf << 7)
        return v

    def write(self, off, size, value):
        m = self.m
        if off not in self.regs:
            self.bad("write", off, value)
        if off == 0x00:
            old = self.regs[0]
            if (value ^ old) & (1 << 18) and (old & (1 << 16) or self.hse_rdy):
                self.note("HSEBYP changed while HSE on (RM0090 6.3.1)")
            self.regs[0] = (value & 0x1D0D00F9) | 0x2         # HSIRDY: HSI stays on in this model
            if value & (1 << 16) and not old & (1 << 16):
                m.after_us(self.HSE_STARTUP_US, self._hse_ready)
            if not value & (1 << 16):
                self.hse_rdy = False
            if value & (1 << 24) and not old & (1 << 24):
                m.after_us(self.PLL_LOCK_US, self._pll_lock)
            if not value & (1 << 24):
                self.pll_rdy = False
        elif off == 0x04:
            if self.regs[0] & (1 << 24):
                self.note("RCC_PLLCFGR written while the PLL is on (RM0090 6.3.2)")
                return
            # bits 31:28, 23, 21:18 and 15 are reserved, kept at their reset value (0x24003010 has bit 29 set)
            if value & 0xF0BC8000 != 0x20000000:
                self.note(f"RCC_PLLCFGR reserved bits written 0x{value & 0xF0BC8000:08x}, not their reset value "
                          "0x20000000 (RM0090 6.3.2: keep at reset value)")
            self.regs[4] = (value & 0x0F437FFF) | 0x20000000
        elif off == 0x08:
            sw = value & 3
            ready = {0: True, 1: self.hse_rdy, 2: self.pll_rdy}.get(sw, False)
            sws = sw if ready else (self.regs[8] >> 2) & 3
            self.regs[8] = (value & ~0xC) | (sws << 2)
            if sws == 2:
                self._check_switch()
            self._retree()
        elif off == 0x0C:
            if value & (1 << 23):                              # CSSC clears CSSF
                self.cssf = False
            self.regs[0x0C] = value & 0x00003F00
        elif off == 0x74:
            if value & (1 << 24):
                self.csr_flags = 0                             # RMVF
            if value & 1:
                self.lsi_on = True
            self.regs[0x74] = value & 0x1
        else:
            self.regs[off] = value

    def fail_hse(self):
        """The crystal stops now (RM0090 6.2.7). With CSSON and the HSE ready: HSE off, CSSF, NMI, and
        when SYSCLK came from the HSE (directly or through the PLL) the switch to HSI with the PLL
        off; the AHB/APB prescalers stay as they were. Without CSSON a SYSCLK from the HSE stops."""
        self.hse_ok = False
        was_ready = self.hse_rdy
        sws = (self.regs[8] >> 2) & 3
        from_hse = sws == 1 or (sws == 2 and self.regs[4] & (1 << 22))
        self.hse_rdy = False
        if not (self.regs[0] & (1 << 16)) or not was_ready:
            return
        if not self.regs[0] & (1 << 19):
            if from_hse:
                from .core import Stop
                raise Stop("the HSE failed without the clock security system: SYSCLK stopped", self.m.pc,
                           self.m.image.symbolize(self.m.pc))
            return
        self.regs[0] &= ~((1 << 16) | (1 << 19))               # HSEON off; the CSS is disabled by hardware
        self.cssf = True
        if from_hse:
            self.regs[0] &= ~(1 << 24)                         # PLL off
            self.pll_rdy = False
            self._lock_due = False
            self.regs[8] &= ~0xF                               # SW = SWS = HSI
            self._retree()
        self.css_events.append((self.m.now_ps(), "css"))
        self.m.set_pending(2)                                  # NMI

    def _hse_ready(self):
        if not self.hse_ok:
            return
        if self.regs[0] & (1 << 16):
            self.hse_rdy = True
            self._maybe_pll()

    def _pll_lock(self):
        self._lock_due = True
        self._maybe_pll()

    def _maybe_pll(self):
        src_ok = self.hse_rdy if self.regs[4] & (1 << 22) else True
        if self.regs[0] & (1 << 24) and getattr(self, "_lock_due", False) and src_ok:
            self.pll_rdy = True


class FlashMap:
    """The part's flash organisation (RM0090 3.3, tables 5-7): `kb` (F_SIZE at 0x1FFF7A22, RM0090 39.2) and the
    DB1M option bit (1 MB parts only). Banks of sectors 16 KB x 4, 64 KB, 128 KB x 7 (a 1 MB bank) from their
    base; FLASH_CR.SNB numbers bank 1's sectors 0-11 as 0-11 and bank 2's sectors 12-23 as 16-27 (RM0090 3.9.7):
      512 KB:          one bank, sectors 0-7 (STM32F429xE): no room for the parameter log
      1 MB, DB1M = 0:  one bank, sectors 0-11; the log's sectors 10, 11 (0x080C0000) share the code's bank
      1 MB, DB1M = 1:  bank 1 sectors 0-7, bank 2 sectors 12-19 from 0x08080000; the log in 18, 19 (0x080C0000)
      2 MB:            bank 1 sectors 0-11, bank 2 sectors 12-23 from 0x08100000; the log in 22, 23 (0x081C0000)
    `sectors`: snb -> (address, bytes, bank); `log`: the two SNBs whose 256 KB the ParamFlash keeps, or None."""

    SIZES = [16, 16, 16, 16, 64] + [128] * 7

    def __init__(self, kb: int = 1024, db1m: bool = False):
        if kb not in (512, 1024, 2048):
            raise VBoardError(f"flash_kb: 512, 1024 or 2048 (the STM32F42x flash sizes modelled; got {kb!r})")
        self.kb, self.db1m = kb, bool(db1m)
        self.sectors = {}
        if kb == 512:
            self._bank(0, 0x08000000, 8, 1)
        elif kb == 1024 and not self.db1m:
            self._bank(0, 0x08000000, 12, 1)
        elif kb == 1024:
            self._bank(0, 0x08000000, 8, 1)
            self._bank(16, 0x08080000, 8, 2)
        else:
            self._bank(0, 0x08000000, 12, 1)
            self._bank(16, 0x08100000, 12, 2)
        if kb == 512:
            self.log = None
        else:
            top = sorted(self.sectors)[-2:]                   # the last two 128 KB sectors of the last bank
            self.log = tuple(top)
        self.dual = kb == 2048 or (kb == 1024 and self.db1m)

    def _bank(self, snb0, base, n, bank):
        a = base
        for k in range(n):
            self.sectors[snb0 + k] = (a, self.SIZES[k] * 1024, bank)
            a += self.SIZES[k] * 1024

    @property
    def param(self):
        """(base, bytes) of the log's two sectors, or None."""
        return (self.sectors[self.log[0]][0], 2 * 128 * 1024) if self.log else None

    def describe(self) -> str:
        if self.kb == 1024:
            return f"1 MB, DB1M = {int(self.db1m)}"
        return "2 MB" if self.kb == 2048 else "512 KB"

    def bank_of(self, addr: int) -> int:
        for a, size, bank in self.sectors.values():
            if a <= addr < a + size:
                return bank
        return 0


class FlashIface(Reg):
    """Embedded flash interface, RM0090 section 3.9: ACR (LATENCY, PRFTEN, ICEN, DCEN, ICRST, DCRST), OPTCR
    and OPTKEYR (the option bytes: BOR_LEV, WDG_SW; RM0090 3.7), and erase/program of the parameter sectors (`param`, a ParamFlash): KEYR (KEY1 then KEY2
    unlocks CR; a wrong key locks it until reset and is a bus error: the run stops), SR (EOP, OPERR,
    WRPERR, PGAERR, PGPERR, PGSERR rc_w1; BSY), CR (PG, SER, SNB, PSIZE, STRT, EOPIE, ERRIE, LOCK).
    STRT with SER erases sector SNB (sectors 10 and 11 only: an erase of the image's sectors stops the
    run); with PG, each write into the parameter sectors programs it: its width must be PSIZE's (else
    PGPERR), bits only go 1 -> 0. Operations finish at once: BSY is never seen set (the core's stall
    for the erase time is not modelled)."""

    name = "FLASH"
    KEY1, KEY2 = 0x45670123, 0xCDEF89AB
    # DS9405 table "Flash memory programming", parallelism x32 (2.7-3.6 V): word program 16 us typical,
    # 100 us maximum; 128 KB sector erase 1 s typical, 2 s maximum (docs/board.md)
    TIMING = {"typ": {"program_us": 16.0, "erase_128k_us": 1_000_000.0},
              "max": {"program_us": 100.0, "erase_128k_us": 2_000_000.0}}

    OPTKEY1, OPTKEY2 = 0x08192A3B, 0x4C5D6E7F
    # the option-byte write (OPTSTRT until BSY clears): RM0090 3.7.2 gives no time; this model's assumption
    OPT_US = 20_000.0

    def __init__(self, m, rcc, hw_watchdog=False, param=None, timing="typ", bor_lev=0b11, fmap=None):
        super().__init__(m)
        rcc.flash = self
        self.param = param
        self.map = fmap if fmap is not None else FlashMap()
        if isinstance(timing, str):
            if timing not in self.TIMING:
                raise ValueError(f"flash_timing: 'typ', 'max' or a dict of program_us, erase_128k_us (got {timing!r})")
            timing = self.TIMING[timing]
        self.program_us, self.erase_us = float(timing["program_us"]), float(timing["erase_128k_us"])
        self.busy = []                  # (t_start_ps, t_end_ps, what) of every operation: BSY set in between
        # OPTCR as loaded from the option bytes (RM0090 3.9.10): reset value 0x0FFFAAED, WDG_SW
        # (bit 5) 0 when the hardware watchdog option is programmed
        # bits 3:2 BOR_LEV: 11 (off) from the factory, 00 level 3 (RM0090 3.7.1, 3.9.10). The option bytes
        # themselves (`opt_bytes`) keep across resets; OPTCR is reloaded from them at every reset with
        # OPTLOCK set, and an OPTSTRT programs them from OPTCR (RM0090 3.7.2). `opt_writes`: (t_ps, value)
        if not 0 <= bor_lev <= 3:
            raise ValueError(f"bor_lev: 0..3, the FLASH_OPTCR BOR_LEV bits (got {bor_lev!r})")
        # bit 30 DB1M: the 1 MB part in two banks (RM0090 3.9.10)
        self.opt_bytes = (0x0FFFAAED & ~(0x20 if hw_watchdog else 0) & ~0xC) | (bor_lev << 2) | \
            ((1 << 30) if self.map.db1m else 0)
        self.opt_writes = []
        self.reset("power-on")

    def reset(self, cause):
        self.acr = 0
        self.cr = 0x80000000           # LOCK
        self.sr = 0
        self._key = 0                   # KEYR sequence: 0 none, 1 KEY1 seen, -1 locked until reset
        self.erases = self.programs = 0
        self.bsy_until = 0              # ps: BSY reads 1 until then
        self.cache_resets = []          # (t_ps, "I" or "D"): ICRST/DCRST set with the cache off
        self.optcr = self.opt_bytes | 0x1          # OPTLOCK set (its reset value)
        self._optkey = 0
        self.m.set_cpi(ws=0)

    def read(self, off, size):
        if off == 0x14:
            return self.optcr
        if off == 0x0C:
            now = self.m.now_ps()
            if now < self.bsy_until and self.m.mmio_repeat >= 2:
                # a loop polling BSY (code outside the busy bank): let time pass to the end or the next event
                t_ev = self.m.next_event_t()
                self.m.skip_to(min(self.bsy_until, t_ev) if t_ev is not None else self.bsy_until)
                now = self.m.now_ps()
            return self.sr | ((now < self.bsy_until) << 16)
        if off == 0x10:
            return self.cr
        if off != 0:
            self.bad("read", off)
        return self.acr

    def write(self, off, size, value):
        if off == 0x04:                 # KEYR
            if self._key == 0 and value == self.KEY1:
                self._key = 1
            elif self._key == 1 and value == self.KEY2:
                self._key = 0
                self.cr &= ~0x80000000
            else:
                self._key = -1
                m = self.m
                raise Stop("FLASH_KEYR wrong key sequence (bus error, CR locked until reset)", m.pc,
                           m.image.symbolize(m.pc), f"0x{value:08x}")
            return
        if off == 0x08:                 # OPTKEYR
            if self._optkey == 0 and value == self.OPTKEY1:
                self._optkey = 1
            elif self._optkey == 1 and value == self.OPTKEY2:
                self._optkey = 0
                self.optcr &= ~0x1
            else:
                self._optkey = -1
                m = self.m
                raise Stop("FLASH_OPTKEYR wrong key sequence (bus error, OPTCR locked until reset)", m.pc,
                           m.image.symbolize(m.pc), f"0x{value:08x}")
            return
        if off == 0x14:                 # OPTCR
            self._write_optcr(value)
            return
        if off == 0x0C:                 # SR: rc_w1
            self.sr &= ~(value & 0xF3)
            return
        if off == 0x10:                 # CR
            if self.m.now_ps() < self.bsy_until and not self.m.debug_access:
                # RM0090 (erase and program operations): FLASH_CR cannot be written while BSY is set; the write
                # stalls the AHB bus, so the core, until BSY clears (whatever bank the operation is in)
                self.note("FLASH_CR written while BSY (RM0090: the bus stalls until BSY clears)")
                self.m.stall_until(self.bsy_until)
            if self.cr & 0x80000000:
                self.note("FLASH_CR written while locked (RM0090 3.9.7: ignored)")
                if value & 0x80000000:
                    return
                return
            self.cr = value & 0x830103FF
            if value & (1 << 16):       # STRT
                self.cr &= ~(1 << 16)
                if self.cr & 0x2:       # SER
                    snb = (self.cr >> 3) & 0x1F
                    m = self.m
                    if snb not in self.map.sectors:
                        raise Stop(f"FLASH erase of a sector this part does not have ({self.map.describe()})", m.pc,
                                   m.image.symbolize(m.pc), f"SNB {snb}")
                    if self.param is None or self.map.log is None or snb not in self.map.log:
                        raise Stop("FLASH erase of a sector outside the parameter sectors", m.pc,
                                   m.image.symbolize(m.pc), f"SNB {snb}")
                    self.param.erase(self.map.log.index(snb))
                    self.erases += 1
                    self._operation(self.erase_us, f"erase sector {snb - 4 if snb >= 16 else snb}",
                                    self.map.sectors[snb][2])
            return
        if off != 0:
            self.bad("write", off, value)
        old = self.acr
        value &= 0x1F0F
        for rst, en, what in ((11, 9, "I"), (12, 10, "D")):
            if value & (1 << rst) and not old & (1 << rst):
                if (old | value) & (1 << en):
                    # RM0090 3.9.1: the reset bit "can be written only when the cache is disabled": taken as
                    # ignored (no reset), before or in the same write as the enable
                    self.note(f"FLASH_ACR.{what}CRST written with {what}CEN = 1 (RM0090 3.9.1: only while "
                              f"the cache is disabled): ignored, the cache not reset")
                    value &= ~(1 << rst)
                else:
                    self.cache_resets.append((self.m.now_ps(), what))
            if value & (1 << en) and value & (1 << rst) and not (old & (1 << en) and old & (1 << rst)):
                self.note(f"FLASH_ACR: {what}CEN set while {what}CRST is still set (RM0090 3.9.1): the cache "
                          f"is held in reset")
        self.acr = value                # ICRST/DCRST stay as written (RM0090 3.9.1): the firmware clears them
        # the wait states count on every instruction while the ART instruction cache is off, or held in reset
        # (ICRST still set: this model's reading, every fetch a miss)
        icache = value & (1 << 9) and not value & (1 << 11)
        self.m.set_cpi(ws=0 if icache else value & 0xF)

    def _write_optcr(self, value):
        """OPTCR (RM0090 3.9.10): ignored while OPTLOCK is set; OPTLOCK written 1 locks it again; OPTSTRT
        programs the option bytes from it (BSY meanwhile, the core stalled as for any flash operation). A change
        of RDP away from 0xAA (read protection: level 2 is irreversible) stops the run."""
        m = self.m
        if self.optcr & 0x1:
            self.note("FLASH_OPTCR written while OPTLOCK is set (RM0090 3.7.2: ignored)")
            return
        if m.now_ps() < self.bsy_until:
            self.note("FLASH_OPTCR written while BSY (RM0090 3.7.2: check BSY first)")
        self.optcr = (value & 0xCFFFFFFF) | (self.optcr & 0x30000000)   # bits 29:28 reserved
        if value & 0x2:                 # OPTSTRT
            if (value >> 8) & 0xFF != (self.opt_bytes >> 8) & 0xFF:
                raise Stop("FLASH option bytes: RDP changed (read protection)", m.pc, m.image.symbolize(m.pc),
                           f"RDP 0x{(value >> 8) & 0xFF:02x}")
            self.optcr &= ~0x2
            self.opt_bytes = self.optcr & ~0x3
            self.opt_writes.append((m.now_ps(), self.opt_bytes))
            self._operation(self.OPT_US, "option bytes")

    def program(self, addr_off: int, size: int, value: int) -> None:
        """A write of `size` bytes at `addr_off` into the parameter sectors (ParamFlash forwards it)."""
        if self.cr & 0x80000000 or not self.cr & 0x1:
            self.sr |= 0x80              # PGSERR: a write without PG (or locked)
            return
        psize = {0: 1, 1: 2, 2: 4, 3: 8}[(self.cr >> 8) & 3]
        if size != psize:
            self.sr |= 0x40              # PGPERR
            return
        self.param.program(addr_off, size, value)
        self.programs += 1
        self._operation(self.program_us, "program", self.map.bank_of(self.map.param[0] + addr_off))

    def _operation(self, dur_us, what, bank=1):
        """An erase or program of dur_us: BSY set meanwhile (RM0090 3.9.5); EOP at the end only with EOPIE
        (RM0090 3.9.5: "set only if the end of operation interrupts are enabled"). The core stalls on every
        fetch from the bank being written (RM0090 3.5.3, 3.5.4): the code is in bank 1, so an operation there
        (the option bytes, the log on the 1 MB single-bank map) runs no instruction until it ends; one in bank 2
        (the log on a dual-bank map) lets the code run, and only a read of bank 2 waits (`busy_bank`)."""
        m = self.m
        t0 = max(m.now_ps(), self.bsy_until)
        self.bsy_until = t0 + int(dur_us * 1e6)
        self.busy_bank = bank
        self.busy.append((t0, self.bsy_until, what))
        if self.cr & (1 << 24):
            m.at(self.bsy_until, lambda: setattr(self, "sr", self.sr | 0x1))
        if bank == 1:
            m.stall_until(self.bsy_until)

    busy_bank = 1

    def read_waits(self, addr: int) -> None:
        """A data read of the flash at addr: while an operation runs in its bank, it waits for the end."""
        if self.m.now_ps() < self.bsy_until and self.map.bank_of(addr) == self.busy_bank and not self.m.debug_access:
            self.m.stall_until(self.bsy_until)


class ParamFlash:
    """The two parameter sectors (flash sectors 10 and 11) as bytes, kept in a file when `path` is given
    (`abcdepth vehicle --board elf --param-file FILE`): read at construction (a missing file is an erased
    flash), written whole after every erase and every programmed word."""

    SECTOR = 128 * 1024

    def __init__(self, path=None):
        self.path = path
        self.data = bytearray(b"\xff" * (2 * self.SECTOR))
        if path is not None and Path(path).exists():
            raw = Path(path).read_bytes()
            self.data[:len(raw)] = raw[:len(self.data)]
        self.iface = None

    def save(self):
        if self.path is not None:
            tmp = Path(str(self.path) + ".tmp")
            tmp.write_bytes(bytes(self.data))
            tmp.replace(self.path)

    def erase(self, sector: int):
        self.data[sector * self.SECTOR:(sector + 1) * self.SECTOR] = b"\xff" * self.SECTOR
        self.save()

    def program(self, off: int, size: int, value: int):
        for k in range(size):
            self.data[off + k] &= (value >> (8 * k)) & 0xFF
        self.save()

    def page(self, base_off: int):
        """The model for one 4 KB page of the region (map_periph gives offsets within a page)."""
        flash = self

        class Page:
            name = "FLASH parameter sectors"
            notes: list = []

            def read(self, off, size):
                o = base_off + off
                if flash.iface is not None:
                    flash.iface.read_waits(flash.iface.map.param[0] + o)
                return int.from_bytes(flash.data[o:o + size], "little")

            def write(self, off, size, value):
                flash.iface.program(base_off + off, size, value)
        return Page()


class PWR(Reg):
    """PWR, RM0090 sections 5.1.4 and 5.4: CR (VOS, ODEN, ODSWEN) and CSR (VOSRDY, ODRDY, ODSWRDY).

    ODRDY comes OD_US after ODEN and ODSWRDY OD_US after ODSWEN (with ODRDY); the times are
    this model's assumption (RM0090 gives none; DS9405 section 6.3 has the over-drive switching
    characteristics). VOS may change only while the PLL is off on the F42x/F43x."""

    name = "PWR"
    OD_US = 20.0

    def __init__(self, m, rcc):
        super().__init__(m, rcc, 0x40, 28)
        rcc.pwr = self
        self.reset("power-on")

    def reset(self, cause):
        self.cr = 0x0000C000
        self.csr = 1 << 14                                    # VOSRDY

    def read(self, off, size):
        if off not in (0, 4):
            self.bad("read", off)
        if not self.clocked():
            return 0
        return self.cr if off == 0 else self.csr

    def write(self, off, size, value):
        if off not in (0, 4):
            self.bad("write", off, value)
        if not self.clocked():
            return
        if off == 4:
            self.csr = (self.csr & ~(1 << 9)) | (value & (1 << 9))
            return
        old = self.cr
        if (value ^ old) & 0xC000 and self.rcc.regs[0] & (1 << 24):
            self.note("PWR_CR.VOS changed with the PLL on (RM0090 5.4.1)")
        self.cr = value & 0x000FFFFF
        if value & (1 << 16) and not old & (1 << 16):
            self.m.after_us(self.OD_US, lambda: self._set(16, 1 << 16))
        if value & (1 << 17) and not old & (1 << 17):
            self.m.after_us(self.OD_US, lambda: self._set(17, 1 << 17) if self.csr & (1 << 16) else None)
        if not value & (1 << 16):
            self.csr &= ~(1 << 16)
        if not value & (1 << 17):
            self.csr &= ~(1 << 17)

    def _set(self, bit, crbit):
        if self.cr & crbit:
            self.csr |= 1 << bit
