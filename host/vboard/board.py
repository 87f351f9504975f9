"""The virtual STM32F429 board: the core, every peripheral model at its RM0090 address, the MS5837.

`VirtualBoard(elf)` loads the image and holds it in reset; `run_us()` runs it. `check()`
boots it and reads back what the registers set up (`abcdepth board --check`).
"""
from __future__ import annotations

import re
from pathlib import Path

from codegen.resources import firmware_dir

from .core import PS, Machine, Stop
from .elf import VBoardError, load_image
from .af_table import af_for
from .i2c import I2C, BusFaults, SensorBridge
from .clock import PWR, RCC, FlashIface, FlashMap, ParamFlash
from .periph import GPIO, IWDG, TIM, TIM11
from .dwt import DWT
from .scs import DBGMCU, SCS
from .usart import USART

# what `make firmware` writes, under the working directory (as the CLI says)
DEFAULT_ELF = Path("build") / "firmware" / "abc-depth.elf"
# the OpenOCD handlers that keep the ESC line safe in a debug halt (issue 24 item 4; debug_halt(script=...))
ESC_HALT_SCRIPT = firmware_dir() / "debug" / "esc_halt.cfg"
BOARD_CONFIG = firmware_dir() / "board" / "board_config.h"
G = 9.80665


def board_config(path: Path = BOARD_CONFIG) -> dict:
    """The default value of every numeric BOARD_* macro in board_config.h (name -> int)."""
    out = {}
    for name, val in re.findall(r"#define\s+(BOARD_\w+)\s+([0-9]+)u?\b", path.read_text()):
        out.setdefault(name, int(val))
    ports = {"BOARD_PORT_A": 0, "BOARD_PORT_B": 1, "BOARD_PORT_C": 2, "BOARD_PORT_D": 3, "BOARD_PORT_E": 4}
    for name, val in re.findall(r"#define\s+(BOARD_\w+_PORT)\s+(BOARD_PORT_[A-E])", path.read_text()):
        out.setdefault(name, ports[val])
    return out


class VirtualBoard:
    """One board; `water()` gives (pressure Pa, temperature 0.01 degC) at the sensor when it converts."""

    def __init__(self, elf: str | Path = DEFAULT_ELF, water=None, sensor_model: str = "30BA",
                 lsi_hz: int = 32_000, hse_hz: int = 8_000_000, omit: tuple = (), hse_ok: bool = True,
                 hsi_hz: int = 16_000_000, hw_watchdog: bool = False, param_file=None,
                 uid: bytes = b"ABCDEPTHVBRD", cpi: int = 1, flash_timing="typ",
                 bor_lev: int = 0b11, flash_kb: int = 1024, db1m: bool = False):
        from host.ms5837_model import MS5837Model

        self.image = load_image(elf)
        self.flash_map = fmap = FlashMap(flash_kb, db1m)   # the part's flash: F_SIZE, DB1M (clock.py)
        m = self.m = Machine(self.image, flash_bytes=flash_kb * 1024, param=fmap.param)
        m.set_cpi(cpi)                            # cycles per instruction (core.py Machine.set_cpi)
        self.scs = SCS(m)
        m.map_periph(0xE000E000, 0x1000, self.scs)
        self.dwt = self.scs.dwt = DWT(m, self.scs)     # DWT_CYCCNT (dwt.py)
        m.map_periph(0xE0001000, 0x1000, self.dwt)
        self.dbgmcu = DBGMCU(m)
        m.map_periph(0xE0042000, 0x400, self.dbgmcu)
        self.rcc = RCC(m, hse_hz=hse_hz, lsi_hz=lsi_hz, hsi_hz=hsi_hz, hse_ok=hse_ok)
        m.map_periph(0x40023800, 0x400, self.rcc)
        self.param_flash = ParamFlash(param_file)
        self.flash = FlashIface(m, self.rcc, hw_watchdog=hw_watchdog, param=self.param_flash, timing=flash_timing,
                                 bor_lev=bor_lev, fmap=fmap)
        self.param_flash.iface = self.flash
        m.map_periph(0x40023C00, 0x400, self.flash)
        if fmap.param is not None:                # the parameter sectors: reads and programming through the model
            for off in range(0, fmap.param[1], 0x1000):
                m.map_periph(fmap.param[0] + off, 0x1000, self.param_flash.page(off))
        # the 96-bit unique device id (RM0090 39.1, 0x1FFF7A10): a fixed, documented value on the virtual board
        if len(uid) != 12:
            raise ValueError("uid: 12 bytes")
        m.uc.mem_map(0x1FFF7000, 0x1000, m.U.UC_PROT_READ)
        m.uc.mem_write(0x1FFF7A10, bytes(uid))
        m.uc.mem_write(0x1FFF7A22, flash_kb.to_bytes(2, "little"))   # F_SIZE, KB (RM0090 39.2)
        self.pwr = PWR(m, self.rcc)
        m.map_periph(0x40007000, 0x400, self.pwr)
        self.gpio = [GPIO(m, self.rcc, n) for n in range(11)]
        for n, g in enumerate(self.gpio):
            m.map_periph(0x40020000 + 0x400 * n, 0x400, g)
        self.tim = {n: TIM(m, self.rcc, n, n - 2) for n in (2, 3, 4, 5)}
        for n, t in self.tim.items():
            m.map_periph(0x40000000 + 0x400 * (n - 2), 0x400, t)
        self.tim11 = TIM11(m, self.rcc)             # the crystal check's capture of HSE_RTC (clock.c)
        m.map_periph(0x40014800, 0x400, self.tim11)
        self.iwdg = IWDG(m, self.rcc, hw=hw_watchdog)
        m.map_periph(0x40003000, 0x400, self.iwdg)
        self.water = water or (lambda: (101325.0, 1500))
        self.sensor = MS5837Model(sensor_model, now_us=lambda: m.now_ps() // 1_000_000, water=lambda: self.water())
        self.bus_faults = BusFaults()
        self.i2c = I2C(m, self.rcc, SensorBridge(self.sensor, self.bus_faults))
        if "i2c1" not in omit:                    # omit: for tests of the unmodelled-access stop
            m.map_periph(0x40005400, 0x400, self.i2c)
        self.usart = USART(m, self.rcc)
        if "usart1" not in omit:
            m.map_periph(0x40011000, 0x400, self.usart)
        gb = self.gpio[1]
        gb.lines[8] = self.i2c.scl_level
        gb.lines[9] = self.i2c.sda_level
        gb.listeners.append(self.i2c.on_gpio)
        ga = self.gpio[0]
        tim3_af = af_for("PA6", "TIM3_CH1")           # DS9405 table 12 (af_table.py)
        self.tim[3].pin_ok = lambda: ga.mode(6) == 2 and ga.af(6) == tim3_af
        ga.on_config.append(lambda: (self.tim[3].sync(), self.tim[3]._record()))   # PA6 taken from (or given to) the timer
        self.debug_env: dict = {}                 # the debugger script's globals (debug_script.py)
        self.t_main = None
        self.loop_entries = 0
        self.hang_next = False
        self.t_hang = None
        if "app_step" in self.image.symbols:
            m.add_code_hook(self.image.func_range("app_step")[0], self._on_app_step)
        m.on_reset.append(lambda cause: setattr(self, "t_main", None))
        m.reset("power-on")

    HANG_ADDR = 0x2002FF00            # top of SRAM3, unused by the image (its RAM ends below 0x20003000)

    def inject_hang(self) -> None:
        """Make the superloop hang at its next app_step: the core spins in `b .` with interrupts on."""
        self.hang_next = True

    def _on_app_step(self):
        if self.hang_next:
            self.hang_next = False
            self.t_hang = self.m.now_ps()
            self.m.uc.mem_write(self.HANG_ADDR, b"\xfe\xe7")
            self.m.uc.reg_write(self.m.A.UC_ARM_REG_PC, self.HANG_ADDR | 1)
            return
        self.loop_entries += 1
        if self.t_main is None:
            self.t_main = self.m.now_ps()
            self.pwm_at_boot = self.tim[3].output()

    def fail_hse_at_us(self, t_us: float) -> None:
        """The crystal stops at emulated time t_us (RCC.fail_hse: CSS, NMI, switch to HSI)."""
        self.m.at(int(t_us * 1e6), self.rcc.fail_hse)

    def debug_halt(self, dur_us: float, script=None, script_delay_us: float = 0.0) -> None:
        """A debugger halts the core for dur_us (C_HALT): no instructions run, time and the bus go on.
        DBGMCU_APB1_FZ decides what stops with it (RM0090 38.16.4): DBG_TIMx_STOP freezes TIM2..5 (the count
        stops and the output keeps its level: TIM.freeze), DBG_IWDG_STOP the watchdog (as set at the halt);
        everything else runs (SysTick stops with the core, ARMv7-M C1.6.1: its wraps pend at most one tick).
        `script`: the debugger's OpenOCD event handlers (debug_script.py, e.g. ESC_HALT_SCRIPT), "halted" run
        script_delay_us after the halt (OpenOCD sees a breakpoint's halt at its next poll), "resumed" at the end;
        a timer whose DBG_TIMx_STOP they change freezes or runs from then on."""
        from . import debug_script

        m = self.m
        t0, dur = m.now_ps(), int(dur_us * 1e6)
        handlers = debug_script.load(script) if script is not None else None
        fz = self.dbgmcu.regs[0x8]
        for n, t in self.tim.items():
            if fz >> (n - 2) & 1:
                t.freeze(t0)
        if fz >> 12 & 1 and self.iwdg.running and self.iwdg.deadline is not None:
            self.iwdg.deadline += dur
        t_end = t0 + dur
        t_script = min(t_end, t0 + int(script_delay_us * 1e6)) if handlers else None

        def advance(t_to):
            while not m._reset_req:
                t_next = m.next_event_t()
                if t_next is None or t_next > t_to:
                    break
                m.skip_to(t_next)
                m._dispatch_due()
            m.skip_to(t_to)

        if handlers:
            advance(t_script)
            if not m._reset_req:
                debug_script.run(handlers["halted"], self, self.debug_env)
                fz = self.dbgmcu.regs[0x8]
                for n, t in self.tim.items():                  # the freeze as the handlers left it
                    if fz >> (n - 2) & 1:
                        if not t.halted:
                            t.freeze(m.now_ps())
                    else:
                        t.unfreeze(m.now_ps())
        advance(t_end)
        for t in self.tim.values():
            t.unfreeze(m.now_ps())
        if handlers:
            debug_script.run(handlers["resumed"], self, self.debug_env)

    # ---- running -------------------------------------------------------------------------------
    @property
    def t_us(self) -> float:
        return self.m.now_ps() / 1e6

    def run_us(self, t_end_us: float) -> None:
        self.m.run_until(int(t_end_us * 1e6))

    def wait_for(self, done, max_us: float, what: str, step_us: float = 100.0) -> None:
        """Run the board until done() holds (checked every step_us of board time); VBoardError after max_us."""
        t_end = self.t_us + max_us
        while not done():
            if self.t_us >= t_end:
                raise VBoardError(f"{what}: not within {max_us:g} µs of board time")
            self.run_us(min(t_end, self.t_us + step_us))

    # ---- a debugger's access over SWD: bus reads, function calls, the thread parked ----------------
    CALL_TRAP = 0x2002FF40            # a called function returns here (`b .`); above the image's RAM, as HANG_ADDR
    PARK_ADDR = 0x2002FF50            # the parked thread idles here (`wfi; b.n PARK_ADDR`)

    def peek(self, addr: int) -> int:
        """The 32-bit word at addr as a debugger reads it over the bus: memory, or the register its model holds.
        A register whose read has a side effect on the silicon (USART DR, I2C SR2, SysTick CSR's COUNTFLAG)
        has it here too; the model's poll-loop shortcuts (time skipped on repeated status reads) do not act."""
        m = self.m
        page = m._pages.get(addr & ~0xFFF)
        if page is None:
            try:
                return m.read_u32(addr)
            except m.U.UcError:
                raise VBoardError(f"peek 0x{addr:08x}: nothing mapped there") from None
        ent = page[(addr & 0xFFF) >> 10]
        if ent is None:
            raise VBoardError(f"peek 0x{addr:08x}: no register model there")
        model, base = ent
        m.debug_access = True
        try:
            return model.read((addr & 0xFFF) - base, 4) & 0xFFFFFFFF
        except Stop as s:
            raise VBoardError(f"peek 0x{addr:08x}: {s.kind} {s.detail}") from None
        finally:
            m.debug_access = False

    def poke(self, addr: int, value: int) -> None:
        """A 32-bit write as a debugger makes it over the bus: memory, or the register model at addr."""
        m = self.m
        page = m._pages.get(addr & ~0xFFF)
        if page is None:
            try:
                m.write_u32(addr, value)
            except m.U.UcError:
                raise VBoardError(f"poke 0x{addr:08x}: nothing mapped there") from None
            return
        ent = page[(addr & 0xFFF) >> 10]
        if ent is None:
            raise VBoardError(f"poke 0x{addr:08x}: no register model there")
        model, base = ent
        m.debug_access = True
        try:
            model.write((addr & 0xFFF) - base, 4, int(value) & 0xFFFFFFFF)
        except Stop as s:
            raise VBoardError(f"poke 0x{addr:08x}: {s.kind} {s.detail}") from None
        finally:
            m.debug_access = False

    def call(self, name: str, *args: int, primask: bool = False, max_us: float = 1_000_000.0) -> int:
        """Call the image's function `name` with up to four word arguments, as a debugger does (GDB's `call`):
        the thread's registers are saved, r0-r3 = args, LR = CALL_TRAP, SP below the thread's, PRIMASK as
        given; the board runs (time, peripherals and interrupts go on) until the function returns; the thread's
        registers are restored and r0 is returned (as an unsigned word). VBoardError when it has not returned
        within max_us of board time, or when the board reset meanwhile (then nothing is restored)."""
        if len(args) > 4:
            raise VBoardError(f"call {name}: at most 4 arguments (got {len(args)})")
        if name not in self.image.symbols:
            raise VBoardError(f"call {name}: no such function in {self.image.path.name}")
        self._done = False
        self._trap_code(self.CALL_TRAP, b"\xfe\xe7", lambda: (setattr(self, "_done", True), self.m.request_halt()))
        return self._borrow(self.image.func_range(name)[0], args, lambda: self._done, max_us, f"call {name}",
                            primask)

    def park(self, done, max_us: float, what: str = "park") -> None:
        """The thread idles in WFI (a debugger's call of `for (;;) __WFI();` with PRIMASK clear) while the
        interrupts and peripherals run, until done() holds (checked every 100 µs of board time); then the thread
        goes on where it was. The superloop does not run meanwhile (nor refresh the watchdog)."""
        self._trap_code(self.PARK_ADDR, b"\x30\xbf\xfd\xe7", None)
        self._borrow(self.PARK_ADDR, (), done, max_us, what, False)

    def _trap_code(self, addr: int, code: bytes, on_hit) -> None:
        m = self.m
        ebss = self.image.symbols.get("_ebss", (0, 0))[0]
        if ebss > addr:
            raise VBoardError(f"{self.image.path.name}: its RAM reaches 0x{ebss:08x}, over the debugger's 0x{addr:08x}")
        m.uc.mem_write(addr, code)
        hooked = getattr(self, "_traps", None)
        if hooked is None:
            hooked = self._traps = {}
        if addr not in hooked:
            hooked[addr] = None
            if code[:2] == b"\x30\xbf":                       # a WFI: the core model's sleep applies to it
                m.wfi_addrs.add(addr)
                m.add_code_hook(addr, m._on_wfi)
            else:
                m.add_code_hook(addr, lambda: hooked[addr] and hooked[addr]())
        if on_hit is not None:
            hooked[addr] = on_hit

    def _borrow(self, pc: int, args, done, max_us: float, what: str, primask: bool):
        m, A, uc = self.m, self.m.A, self.m.uc
        t_thread = self.t_us + 10_000.0
        while m.active:                       # an interrupt handler is running: let it return first
            if self.t_us >= t_thread:
                raise VBoardError(f"{what}: the core stays in exception {m.active[-1][0]} (not Thread mode) "
                                  "for 10 ms of board time")
            self.run_us(self.t_us + 1.0)
        names = [f"R{i}" for i in range(13)] + ["SP", "LR", "PC", "XPSR", "PRIMASK", "BASEPRI", "FPSCR"] + \
            [f"S{i}" for i in range(32)]
        ids = [getattr(A, f"UC_ARM_REG_{n}") for n in names]
        saved = [uc.reg_read(i) for i in ids]
        sleeping, resets = m.sleeping, m.resets
        sp = saved[13]
        for k, v in enumerate(args):
            uc.reg_write(getattr(A, f"UC_ARM_REG_R{k}"), int(v) & 0xFFFFFFFF)
        uc.reg_write(A.UC_ARM_REG_SP, (sp - 8) & ~7)
        uc.reg_write(A.UC_ARM_REG_LR, self.CALL_TRAP | 1)
        uc.reg_write(A.UC_ARM_REG_XPSR, 0x01000000)
        uc.reg_write(A.UC_ARM_REG_PRIMASK, int(bool(primask)))
        uc.reg_write(A.UC_ARM_REG_BASEPRI, 0)
        uc.reg_write(A.UC_ARM_REG_PC, pc | 1)
        m.sleeping = False
        t_end = self.t_us + max_us
        try:
            while not done():
                if m.resets != resets:
                    cause = m.reset_log[-1][1] if m.reset_log else "?"
                    raise VBoardError(f"{what}: the board reset ({cause}) before it was done")
                if self.t_us >= t_end:
                    raise VBoardError(f"{what}: not done within {max_us:g} µs of board time")
                self.run_us(min(t_end, self.t_us + 100.0))
            r0 = uc.reg_read(A.UC_ARM_REG_R0)
        finally:
            if m.resets == resets:
                for i, v in zip(ids, saved):
                    uc.reg_write(i, v)
                m.sleeping = sleeping
        return r0 & 0xFFFFFFFF

    # ---- the firmware's RAM (debug info: what a debugger would read over SWD) -------------------------
    def app_field(self, name: str, signed: bool = True) -> int:
        base = self.image.sym("g_app")
        off = self.image.struct_offsets("app")
        if "." in name:
            sub, fld = name.split(".")
            inner = {"ctl": "abc_state", "sensor": None}[sub]
            addr = base + off[sub] + self.image.struct_offsets(inner)[fld]
        else:
            addr = base + off[name]
        if name in ("pwm_us",):
            return int.from_bytes(self.m.uc.mem_read(addr, 2), "little")
        if name == "mode":
            return self.m.read_u32(addr)
        return self.m.read_i32(addr) if signed else self.m.read_u32(addr)

    def set_app_field(self, name: str, value: int) -> None:
        self.m.write_u32(self.image.sym("g_app") + self.image.struct_offsets("app")[name], value)

    def sample_count(self) -> int:
        sens = self.image.struct_offsets("app")["sensor"]
        off = self.image.struct_offsets("ms5837_dev_t")["sample_count"]
        return self.m.read_u32(self.image.sym("g_app") + sens + off)

    def board_diag(self) -> dict:
        """g_board_diag as the firmware keeps it (board_diag_t)."""
        base = self.image.sym("g_board_diag")
        offs = self.image.struct_offsets("board_diag_t")
        out = {}
        for n, o in offs.items():
            v = self.m.read_u32(base + o)
            out[n] = v & 0xFFFF if n == "pwm_us" else (v - (1 << 32) if v >> 31 else v)
        return out

    def notes(self) -> list[str]:
        out = []
        for p in self.m.periphs:
            out.extend(getattr(p, "notes", []))
        return out

    # ---- check --------------------------------------------------------------------------------
    def check(self, max_ms: float = 300.0) -> dict:
        """Boot to the first published sample (or max_ms); the figures the registers set up."""
        t = 0.0
        while self.t_main is None and t < max_ms:
            t += 1.0
            self.run_us(t * 1000)
        if self.t_main is None:
            raise VBoardError(f"the image did not reach the superloop within {max_ms:g} ms")
        boot_ms = self.t_main / 1e9
        while self.sample_count() == 0 and t < max_ms:
            t += 0.5
            self.run_us(t * 1000)
        first = t if self.sample_count() else None
        out = self.pwm_at_boot
        tim3 = self.tim[3]
        tick_us = (tim3.psc_a + 1) * 1e6 / tim3.f if tim3.f else None
        return {"boot_ms": round(boot_ms, 3), "sysclk_hz": self.rcc.tree()["sysclk_hz"],
                "pwm_period_us": None if out is None else round(out[0], 3),
                "pwm_resolution_us": None if tick_us is None else round(tick_us, 4),
                "pwm_pulse_us_at_boot": None if out is None else round(out[1], 3),
                "uart_baud": round(self.usart.baud(), 2), "i2c_hz": round(self.i2c.scl_hz(), 1),
                "watchdog_timeout_ms": round(self.iwdg.timeout_ps() / 1e9, 3) if self.iwdg.running else None,
                "first_sample_ms": first}

    def pins(self) -> dict:
        """(mode, otype, af) of each pin of board_config.h's table, as the image set them, against what the pin
        needs: the alternate function, open-drain for I2C, and the AF number that DS9405 table 12 gives the pin
        for its function (af_table.py; None when the pin has no such function)."""
        cfg = board_config()
        pwm_fn = f"TIM{cfg['BOARD_PWM_TIMER']}_CH{cfg['BOARD_PWM_CHANNEL']}"
        pins = {"PWM": ("BOARD_PWM_PORT", "BOARD_PWM_PIN", pwm_fn, 0),
                "I2C_SCL": ("BOARD_I2C_SCL_PORT", "BOARD_I2C_SCL_PIN", "I2C1_SCL", 1),
                "I2C_SDA": ("BOARD_I2C_SDA_PORT", "BOARD_I2C_SDA_PIN", "I2C1_SDA", 1),
                "UART_TX": ("BOARD_UART_TX_PORT", "BOARD_UART_TX_PIN", "USART1_TX", 0),
                "UART_RX": ("BOARD_UART_RX_PORT", "BOARD_UART_RX_PIN", "USART1_RX", 0)}
        out = {}
        for name, (port, pin, fn, od) in pins.items():
            g, p = self.gpio[cfg[port]], cfg[pin]
            got = (g.mode(p), g.otype(p), g.af(p))
            label = f"P{'ABCDE'[cfg[port]]}{p}"
            out[name] = {"pin": label, "function": fn, "want": (2, od, af_for(label, fn)), "got": got}
        return out


def check_problems(fig: dict, profile, board: VirtualBoard | None = None) -> list[str]:
    """One line per figure outside the profile's (and board_config.h's) values."""
    cfg = board_config()
    bad = []
    period = 1e6 / profile.firmware["pwm_frame_hz"]

    def want(name, ok, expect):
        if fig.get(name) is None or not ok(fig[name]):
            bad.append(f"{name}: {fig.get(name)} (want {expect})")

    want("sysclk_hz", lambda v: v == cfg["BOARD_SYSCLK_HZ"], cfg["BOARD_SYSCLK_HZ"])
    want("pwm_period_us", lambda v: abs(v - period) <= 0.001 * period, f"{period:g} µs within 0.1 %")
    want("pwm_resolution_us", lambda v: abs(v - 1.0) < 1e-6, "1 µs")
    want("pwm_pulse_us_at_boot", lambda v: abs(v - profile.neutral_us) < 1e-6, f"neutral {profile.neutral_us:g} µs")
    baud = profile.telemetry["baud"]
    want("uart_baud", lambda v: abs(v - baud) <= 0.02 * baud, f"{baud} within 2 %")
    i2c = cfg["BOARD_I2C_SPEED_HZ"]
    want("i2c_hz", lambda v: abs(v - i2c) <= 0.05 * i2c, f"{i2c} within 5 %")
    wd = cfg["BOARD_IWDG_TIMEOUT_MS"]
    want("watchdog_timeout_ms", lambda v: abs(v - wd) <= 0.01 * wd, f"{wd} ms")
    want("first_sample_ms", lambda v: v is not None, "a sample")
    if board is not None:
        for name, p in board.pins().items():
            if tuple(p["want"]) != tuple(p["got"]):
                if p["want"][2] is None:
                    bad.append(f"pin {name} {p['pin']}: has no {p['function']} (DS9405 table 12)")
                else:
                    bad.append(f"pin {name} {p['pin']}: (mode, otype, af) = {p['got']} (want {p['want']}: "
                               f"{p['function']} is AF{p['want'][2]}, DS9405 table 12)")
        bad.extend(f"note: {n}" for n in board.notes() if "clock off" not in n)
    return bad
