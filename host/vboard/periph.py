"""Register models of GPIO, the general-purpose timers and the IWDG (RM0090); the Reg base class.

Each model implements the registers the firmware uses, with their reset values and the
behaviour the firmware depends on; other offsets stop the run. A peripheral whose bus clock is
off in RCC reads 0 and ignores writes, as the silicon does, and the access is noted.
"""
from __future__ import annotations

from .core import PS, Stop



class Reg:
    """Base: the machine, notes (configuration problems seen), and a clock-enable check."""

    name = "?"

    def __init__(self, m, rcc=None, enr=None, bit=None):
        self.m, self.rcc, self.enr, self.bit = m, rcc, enr, bit
        self.notes: list[str] = []

    def note(self, text: str) -> None:
        if text not in self.notes:
            self.notes.append(text)

    def clocked(self) -> bool:
        if self.rcc is None:
            return True
        on = bool(self.rcc.regs[self.enr] >> self.bit & 1)
        if not on:
            self.note(f"{self.name} accessed with its clock off (RCC +0x{self.enr:02x} bit {self.bit})")
        return on

    def bad(self, what, off, value=None):
        m = self.m
        v = "" if value is None else f" <- 0x{value:x}"
        raise Stop(f"unmodelled {self.name} {what}", m.pc, m.image.symbolize(m.pc), f"offset 0x{off:02x}{v}")


class GPIO(Reg):
    """GPIO port, RM0090 section 8.4: MODER, OTYPER, OSPEEDR, PUPDR, IDR, ODR, BSRR, LCKR, AFRL, AFRH.

    IDR is the pin level: an output drives its ODR bit (open drain: 0 or released); a released
    or input pin reads its pull-up/down, and the I2C bus lines read low while any device holds
    them (wired AND, see i2c.py)."""

    RESET = {0: (0xA8000000, 0x0C000000, 0x64000000), 1: (0x00000280, 0x000000C0, 0x00000100)}

    def __init__(self, m, rcc, port):
        super().__init__(m, rcc, 0x30, port)
        self.port = port
        self.name = f"GPIO{'ABCDEFGHIJK'[port]}"
        self.lines = {}                 # pin -> callable giving False while something external holds it low
        self.listeners = []             # fn(port, pin, level) on a change of a driven level
        self.on_config = []             # fn() after a write of MODER or AFRL/AFRH (a pin changes function)
        self.reset("power-on")

    def reset(self, cause):
        moder, ospeed, pupd = self.RESET.get(self.port, (0, 0, 0))
        self.r = {0x00: moder, 0x04: 0, 0x08: ospeed, 0x0C: pupd, 0x14: 0, 0x1C: 0, 0x20: 0, 0x24: 0}

    def mode(self, pin):
        return (self.r[0] >> (2 * pin)) & 3

    def af(self, pin):
        return (self.r[0x20 if pin < 8 else 0x24] >> (4 * (pin & 7))) & 0xF

    def otype(self, pin):
        return (self.r[4] >> pin) & 1

    def pupd(self, pin):
        return (self.r[0xC] >> (2 * pin)) & 3

    def level(self, pin) -> int:
        mode, odr = self.mode(pin), (self.r[0x14] >> pin) & 1
        if mode == 1 and self.otype(pin) == 0:
            return odr
        released = not (mode == 1 and odr == 0)
        ext = self.lines.get(pin)
        if ext is not None:
            return int(released and ext())
        if mode == 1:
            return odr
        return 1 if self.pupd(pin) == 1 else 0

    def read(self, off, size):
        if off == 0x10:
            if not self.clocked():
                return 0
            return sum(self.level(p) << p for p in range(16))
        if off == 0x18:
            return 0
        if off not in self.r:
            self.bad("read", off)
        return self.r[off] if self.clocked() else 0

    def write(self, off, size, value):
        if off not in self.r and off != 0x18:
            self.bad("write", off, value)
        if not self.clocked():
            return
        before = [self.level(p) for p in range(16)] if self.listeners else None
        if off == 0x18:
            odr = self.r[0x14]
            odr |= value & 0xFFFF
            odr &= ~(value >> 16) & 0xFFFF
            odr |= value & 0xFFFF                   # BS wins over BR (RM0090 8.4.7)
            self.r[0x14] = odr
        else:
            self.r[off] = value
        if off in (0x00, 0x20, 0x24):
            for fn in self.on_config:
                fn()
        if before is not None:
            for p in range(16):
                lv = self.level(p)
                if lv != before[p]:
                    for fn in self.listeners:
                        fn(self.port, p, lv)


class TIM(Reg):
    """General-purpose timer TIM2..TIM5, RM0090 section 18.4, up-counting, edge-aligned.

    The counter runs at f_TIM / (PSC + 1) from CEN; an update (UG, or the counter passing ARR)
    loads PSC always, ARR when ARPE = 1 and CCRx when OCxPE = 1 from their preload registers
    (section 18.3.2, 18.3.9), otherwise writes take effect at once. Channel 1 in PWM mode 1
    (OC1M = 110) with CC1E drives its pin high while CNT < CCR1: pulse = CCR1 ticks, period =
    ARR + 1 ticks. The timer clock is RCC's tim_apb1_hz, followed when it changes (clock_changed)."""

    def __init__(self, m, rcc, n, enbit):
        super().__init__(m, rcc, 0x40, enbit)
        self.n = n
        self.name = f"TIM{n}"
        self.bits32 = n in (2, 5)
        self.trace: list = []            # (t_ps, (period_us, pulse_us) or None): changes of the CH1 output
        self.pin_ok = lambda: True
        self.on_ccr1 = []                # fn(value) on each CCR1 write
        # (t_ps, high_us, pulse_us): CH1 pulses cut short on the pin -- the output stopped (a reset, the pin
        # taken from the timer, the counter stopped) while the pin was high, after high_us of pulse_us
        self.cut_pulses: list = []
        self.held: list = []             # [t_from_ps, t_to_ps, level] of every debug freeze (freeze())
        if not hasattr(rcc, "timers"):
            rcc.timers = []
        rcc.timers.append(self)
        self.reset("power-on")

    def clock_changed(self, f_new):
        """The timer clock changed (a switch of SYSCLK, e.g. to HSI by the clock security system, with the APB1
        prescaler kept): a running counter goes on from its count at the new rate (RM0090 6.2: the timers are
        clocked from the APB1 timer clock; nothing latches it at CEN)."""
        if not (self.cr1 & 1) or not self.f or f_new == self.f or not f_new:
            return
        now = self.m.now_ps()
        self.sync(now)
        self.cnt0, self.t0 = self.cnt(now), now
        self.f = f_new
        self._record(now)

    def pre_reset(self):
        """Just before a reset (every model still as it was): the overflows up to now, and a pulse the reset cuts."""
        self.sync()
        if self.trace:
            self._cut_check(self.m.now_ps(), self.trace[-1][1], None)

    def reset(self, cause):
        self.cr1 = self.dier = self.sr = self.ccmr1 = self.ccmr2 = self.ccer = 0
        self.psc = self.psc_a = 0
        self.arr = self.arr_a = 0xFFFFFFFF if self.bits32 else 0xFFFF
        self.ccr = [0, 0, 0, 0]
        self.ccr_a = [0, 0, 0, 0]
        self.cnt0 = 0
        self.t0 = self.m.now_ps()
        self.f = 0
        self._record()

    def _tick_ps(self):
        return (self.psc_a + 1) * PS / self.f

    def _ticks(self, t):
        if not (self.cr1 & 1) or not self.f or self.halted:
            return 0
        return int((t - self.t0) * self.f // ((self.psc_a + 1) * PS))

    def _update(self):
        self.psc_a = self.psc
        if self.cr1 & 0x80:
            self.arr_a = self.arr
        for ch in range(4):
            if self._ocpe(ch):
                self.ccr_a[ch] = self.ccr[ch]

    def _ocpe(self, ch):
        reg = self.ccmr1 if ch < 2 else self.ccmr2
        return bool(reg >> (3 + 8 * (ch & 1)) & 1)

    def sync(self, t=None):
        """Process the overflows (updates) up to time t."""
        t = self.m.now_ps() if t is None else t
        if not (self.cr1 & 1) or not self.f:
            return
        n = self._ticks(t)
        top = self.arr_a + 1
        if self.cnt0 + n >= top:                     # at least one overflow: the first one loads the preloads
            t_ov = self.t0 + int((top - self.cnt0) * (self.psc_a + 1) * PS / self.f)
            self.sr |= 1
            self.t0, self.cnt0 = t_ov, 0
            self._update()
            self._last_update_t = t_ov
            self._record(t_ov)
            top = self.arr_a + 1
            n = self._ticks(t)
            k = n // top
            if k:
                self.t0 += int(k * top * (self.psc_a + 1) * PS / self.f)

    def cnt(self, t=None):
        self.sync(t)
        return (self.cnt0 + self._ticks(self.m.now_ps() if t is None else t)) % (self.arr_a + 1)

    halted = False

    def freeze(self, t_ps):
        """DBGMCU DBG_TIMx_STOP with the core halted (RM0090 38.16.4): the counter stops, and the output with
        it keeps the level it had -- high for the whole halt when the halt came within a pulse. No edges
        meanwhile (output() None); `held` lists [t_from_ps, t_to_ps, level] of every freeze."""
        self.sync(t_ps)
        level = 0
        if self.output() is not None:
            level = int(self.cnt(t_ps) < min(self.ccr_a[0], self.arr_a + 1))
        if self.cr1 & 1 and self.f:
            self.cnt0 = self.cnt(t_ps)
            self.t0 = t_ps
        self.halted = True
        self.held.append([t_ps, None, level])
        self._record(t_ps)

    def unfreeze(self, t_ps):
        """The counter goes on from the count it stopped at (the core resumed, or DBG_TIMx_STOP cleared)."""
        if not self.halted:
            return
        self.t0 = t_ps
        self.halted = False
        self.held[-1][1] = t_ps
        self._record(t_ps)

    def output(self):
        """(period_us, pulse_us) of CH1 in PWM mode 1, or None when the pin makes no pulses."""
        if self.halted or not (self.cr1 & 1) or not self.f or not (self.ccer & 1) or ((self.ccmr1 >> 4) & 7) != 6 or \
                not self.pin_ok():
            return None
        tick_us = (self.psc_a + 1) * 1e6 / self.f
        period = (self.arr_a + 1) * tick_us
        return (period, min(self.ccr_a[0], self.arr_a + 1) * tick_us)

    def _record(self, t=None):
        o = self.output()
        if not self.trace or self.trace[-1][1] != o:
            t = self.m.now_ps() if t is None else t
            if self.trace:
                self._cut_check(t, self.trace[-1][1], o)
            self.trace.append((t, o))

    def _cut_check(self, t, old, new):
        """The output changes from `old` to `new` at t: was a pulse in progress cut short?"""
        if old is None or self.halted or not self.f:
            return
        if t == getattr(self, "_last_update_t", None):
            return                                      # at an update event: the new frame starts with its pulse
        tick_us = (self.psc_a + 1) * 1e6 / self.f
        tps = (self.psc_a + 1) * PS / self.f
        high_us = int((t - self.t0) // tps + self.cnt0) % (self.arr_a + 1) * tick_us if self.cr1 & 1 else \
            self.cnt0 * tick_us
        if high_us < old[1] and (new is None or new[1] <= high_us):
            self.cut_pulses.append((t, high_us, old[1]))

    OFFS = {0x00: "cr1", 0x04: "cr2", 0x08: "smcr", 0x0C: "dier", 0x10: "sr", 0x14: "egr", 0x18: "ccmr1",
            0x1C: "ccmr2", 0x20: "ccer", 0x24: "cnt", 0x28: "psc", 0x2C: "arr", 0x34: "ccr1", 0x38: "ccr2",
            0x3C: "ccr3", 0x40: "ccr4"}

    def read(self, off, size):
        if off not in self.OFFS:
            self.bad("read", off)
        if not self.clocked():
            return 0
        self.sync()
        if off == 0x24:
            if self.m.mmio_repeat >= 2 and self.f and self.cr1 & 1:
                # a loop reading only this counter (a delay): let time pass to its next tick
                now = self.m.now_ps()
                tick = (self.psc_a + 1) * PS / self.f
                nxt = self.t0 + (int((now - self.t0) // tick) + 1) * tick
                t_ev = self.m.next_event_t()
                self.m.skip_to(int(min(nxt, t_ev) if t_ev is not None else nxt) + 1)
            return self.cnt()
        if off == 0x00:
            return self.cr1
        if off == 0x10:
            return self.sr
        if off == 0x18:
            return self.ccmr1
        if off == 0x1C:
            return self.ccmr2
        if off == 0x20:
            return self.ccer
        if off == 0x28:
            return self.psc
        if off == 0x2C:
            return self.arr
        if off == 0x0C:
            return self.dier
        if 0x34 <= off <= 0x40:
            return self.ccr[(off - 0x34) >> 2]
        return 0

    def write(self, off, size, value):
        if off not in self.OFFS:
            self.bad("write", off, value)
        if not self.clocked():
            return
        now = self.m.now_ps()
        self.sync(now)
        mask = 0xFFFFFFFF if self.bits32 else 0xFFFF
        if off == 0x00:
            if value & 0x70:
                self.note(f"{self.name}: down/centre-aligned counting is not modelled")
            if value & 1 and not self.cr1 & 1:
                self.f = self.rcc.tree()["tim_apb1_hz"]
                self.t0 = now
            elif not value & 1 and self.cr1 & 1:
                self.cnt0 = self.cnt(now)
            self.cr1 = value & 0x3FF
            if not self.cr1 & 0x80:
                self.arr_a = self.arr
        elif off == 0x10:
            self.sr &= value
        elif off == 0x14:
            if value & 1:                                       # UG
                self.f = self.f or self.rcc.tree()["tim_apb1_hz"]
                self._update()
                self.cnt0, self.t0 = 0, now
                self.sr |= 1
        elif off == 0x18:
            self.ccmr1 = value
        elif off == 0x1C:
            self.ccmr2 = value
        elif off == 0x20:
            self.ccer = value
        elif off == 0x24:
            self.cnt0, self.t0 = value & mask, now
        elif off == 0x28:
            self.psc = value & 0xFFFF
        elif off == 0x2C:
            self.arr = value & mask
            if not self.cr1 & 0x80:
                self.arr_a = self.arr
        elif off == 0x0C:
            self.dier = value
        elif 0x34 <= off <= 0x40:
            ch = (off - 0x34) >> 2
            self.ccr[ch] = value & mask
            if ch == 0:
                for fn in self.on_ccr1:
                    fn(value & mask)
            if not self._ocpe(ch):
                self.ccr_a[ch] = self.ccr[ch]
        self._record(now)


class IWDG(Reg):
    """Independent watchdog, RM0090 section 21.3-21.4: KR keys, PR, RLR, SR (PVU, RVU).

    Clocked by the LSI (lsi_hz, nominal 32 kHz); timeout = 4 * 2^PR * (RLR + 1) / f_LSI. PR/RLR
    writes need the 0x5555 key; the new values take PVU/RVU time (5 LSI periods) to reach the
    LSI domain, and a reload uses the values in force. On expiry: a system reset with IWDGRSTF.
    Once started it runs until a power-on reset: the watchdog reset restarts it off, and the
    firmware starts it again -- unless the hardware watchdog option is programmed (hw=True,
    option byte WDG_SW = 0, RM0090 21.3.1): then it runs from every reset at its reset values
    (PR 0, RLR 0xFFF: 512 ms at 32 kHz)."""

    name = "IWDG"

    def __init__(self, m, rcc, hw=False):
        super().__init__(m)
        self.rcc = None
        self.lsi_hz = rcc.lsi_hz
        self._rcc = rcc
        self.hw = hw
        self.expiries = 0
        self.reloads = 0                # 0xAAAA keys while running, over every reset (the superloop's refreshes)
        self.min_slack_ps = None        # the least time left before expiry seen at a reload (a test's margin)
        self.reset("power-on")

    def reset(self, cause):
        self.running = False
        self.unlocked = False
        self.pr = self.pr_a = 0
        self.rlr = self.rlr_a = 0xFFF
        self.sr = 0
        self.deadline = None
        self.ev = None
        if self.hw:
            self._rcc.lsi_on = True
            self.running = True
            self._reload()

    def timeout_ps(self):
        return 4 * (1 << self.pr_a) * (self.rlr_a + 1) * PS // self.lsi_hz

    def _reload(self):
        now = self.m.now_ps()
        if self.deadline is not None:
            slack = self.deadline - now
            self.min_slack_ps = slack if self.min_slack_ps is None else min(self.min_slack_ps, slack)
        self.deadline = now + self.timeout_ps()
        if self.ev is None:
            self.ev = self.m.at(self.deadline, self._check)

    def _check(self):
        self.ev = None
        if not self.running:
            return
        if self.m.now_ps() < self.deadline:
            self.ev = self.m.at(self.deadline, self._check)
            return
        self.expiries += 1
        self.m.request_reset("watchdog")

    def read(self, off, size):
        if off == 0x0C:
            return self.sr
        if off == 0x04:
            return self.pr
        if off == 0x08:
            return self.rlr
        if off == 0x00:
            return 0
        self.bad("read", off)

    def write(self, off, size, value):
        value &= 0xFFFF
        if off == 0x00:
            if value == 0xCCCC:
                self._rcc.lsi_on = True
                if not self.running:
                    self.running = True
                    self._reload()
            elif value == 0x5555:
                self.unlocked = True
            elif value == 0xAAAA:
                self.unlocked = False
                if self.running:
                    self.reloads += 1
                    self._reload()
            else:
                self.unlocked = False
        elif off in (0x04, 0x08):
            if not self.unlocked:
                self.note("IWDG_PR/RLR written without the 0x5555 key: ignored")
                return
            bit = 1 if off == 0x04 else 2
            if off == 0x04:
                self.pr = value & 7
            else:
                self.rlr = value & 0xFFF
            self.sr |= bit
            self.m.after_us(5 * 1e6 / self.lsi_hz, lambda: self._latch(bit))
        else:
            self.bad("write", off, value)

    def _latch(self, bit):
        if bit == 1:
            self.pr_a = self.pr
        else:
            self.rlr_a = self.rlr
        self.sr &= ~bit


class TIM11(Reg):
    """TIM11 as the crystal check uses it (RM0090 19.6): CH1 input capture of HSE_RTC = HSE / RTCPRE
    (TIM11_OR TI1_RMP = 10 only: 00, 01 and 11 connect the GPIO pin, whose input is not modelled, so no edge
    is captured; RCC_CFGR RTCPRE, RM0090 6.3.3) with the IC1 prescaler (CCMR1 IC1PSC), the
    counter at the APB2 timer clock / (PSC + 1) up to ARR. Captures are computed when SR or CCR1 is read:
    HSE_RTC edges at k * RTCPRE / f_HSE from power-on (only while the HSE is ready), every IC1PSC-th edge
    after CC1E captures CNT, sets CC1IF (CC1OF when CC1IF was still set); a CCR1 read clears CC1IF. The
    counter's clock is taken as constant from CEN on (the check runs on HSI with the dividers at 1)."""

    name = "TIM11"

    def __init__(self, m, rcc):
        super().__init__(m, rcc, 0x44, 18)
        self.captures = []             # (t_ps, ccr) of every capture the image read
        self.reset("power-on")

    def reset(self, cause):
        self.r = {0x00: 0, 0x0C: 0, 0x10: 0, 0x14: 0, 0x18: 0, 0x20: 0, 0x24: 0, 0x28: 0, 0x2C: 0xFFFF,
                  0x34: 0, 0x50: 0}
        self.t_cen = None
        self.n_cc1e = None             # index of the last HSE_RTC edge before CC1E was set
        self.j_seen = 0                # captures accounted for (CC1IF/CCR1)

    def _edge_ps(self):
        rtcpre = (self.rcc.regs[0x08] >> 16) & 0x1F
        if rtcpre < 2 or not self.rcc.hse_rdy or self.r[0x50] & 3 != 0b10:
            return None
        return rtcpre * 1e12 / self.rcc.hse_hz

    def _cnt_at(self, t_ps):
        if self.t_cen is None:
            return self.r[0x24]
        f = self.rcc.tree()["tim_apb2_hz"] / (self.r[0x28] + 1)
        return int((t_ps - self.t_cen) * f / 1e12) % (self.r[0x2C] + 1)

    def _update(self):
        """Captures up to now: CC1IF, CC1OF and CCR1."""
        per = self._edge_ps()
        if per is None or self.n_cc1e is None or not self.r[0x18] & 3 == 1:
            return
        psc = 1 << ((self.r[0x18] >> 2) & 3)
        now = self.m.now_ps()
        j = int((now / per - self.n_cc1e) // psc)
        if j > self.j_seen:
            if self.r[0x10] & 0x2 or j > self.j_seen + 1:
                self.r[0x10] |= 1 << 9        # CC1OF
            self.r[0x10] |= 0x2               # CC1IF
            t_cap = (self.n_cc1e + j * psc) * per
            self.r[0x34] = self._cnt_at(t_cap)
            self.j_seen = j

    def read(self, off, size):
        if off not in self.r:
            self.bad("read", off)
        if not self.clocked():
            return 0
        if off in (0x10, 0x34):
            self._update()
        if off == 0x24:
            return self._cnt_at(self.m.now_ps())
        v = self.r[off]
        if off == 0x34:
            self.r[0x10] &= ~0x2              # reading CCR1 clears CC1IF
            self.captures.append((self.m.now_ps(), v))
        return v

    def write(self, off, size, value):
        if off not in self.r:
            self.bad("write", off, value)
        if not self.clocked():
            return
        now = self.m.now_ps()
        if off == 0x10:
            self._update()
            self.r[0x10] &= value              # rc_w0
            return
        if off == 0x00:
            if value & 1 and self.t_cen is None:
                self.t_cen = now
            elif not value & 1:
                self.r[0x24], self.t_cen = self._cnt_at(now), None
        if off == 0x20:
            if value & 1 and not self.r[0x20] & 1:
                per = self._edge_ps()
                self.n_cc1e = None if per is None else int(now // per)
                self.j_seen = 0
            elif not value & 1:
                self.n_cc1e = None
        self.r[off] = value & 0xFFFF
