"""Cross build of the STM32F429 board layer (firmware_stm32/Makefile) and checks of the ELF.

Runs `make -C firmware_stm32 board-test-elf BUILD=<tmp>` with arm-none-eabi-gcc (skipped with
the install line when the cross compiler is absent), then reads the self-test ELF, with
pyelftools when it is installed and with the binutils of the toolchain in any case:

* a build without a single warning, every board object and the MS5837 driver object made;
* the vector table at 0x08000000: initial SP inside SRAM (8-byte aligned, = _estack), a Thumb
  reset vector equal to Reset_Handler | 1 and to the ELF entry, SysTick and the USART IRQ
  entries on the board's handlers, every other entry a Thumb address in flash or a reserved 0;
* .data, .bss and the stack in SRAM, .data loaded from flash;
* hard-float ABI attributes; no soft-float helpers, no heap, no stdio linked in.
"""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FW = ROOT / "firmware_stm32"
CONFIG_H = FW / "board" / "board_config.h"

CROSS = "arm-none-eabi-"
INSTALL_HINT = "apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi"

FLASH = (0x08000000, 0x08000000 + 1024 * 1024)
SRAM = (0x20000000, 0x20000000 + 192 * 1024)

BOARD_OBJECTS = ["startup", "clock", "systick", "board", "pwm", "i2c", "uart", "iwdg", "hal_stm32"]
# RM0090 table 62: USART interrupt numbers (vector index = 16 + n).
USART_IRQN = {1: 37, 2: 38, 3: 39, 6: 71}
VECTOR_ENTRIES = 16 + 91
RESERVED_SLOTS = {7, 8, 9, 10, 13}

# Soft-float runtime helpers (ARM RTABI and libgcc names): none may be linked in.
SOFT_FLOAT = re.compile(
    r"^(__aeabi_(d|f)(add|sub|rsub|mul|div|cmp\w*|2\w+|neg)|__aeabi_[ui]?l?2[df]|__aeabi_[ui]2[df]"
    r"|__(add|sub|mul|div|neg)[sd]f3|__(extend|trunc)\w*[sd]f2|__fix\w*[sd]fsi|__float\w*si[sd]f"
    r"|__(eq|ne|lt|le|gt|ge|unord)[sd]f2)$")
FORBIDDEN = re.compile(r"^(_?malloc|_?free|_?calloc|_?realloc|_sbrk|_?printf|_?puts|__assert_func)$")

NO_TOOLCHAIN = f"arm-none-eabi-gcc not installed (Debian: {INSTALL_HINT})"


# --------------------------------------------------------------------------------------------
# Build once per module
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def build(tmp_path_factory):
    if shutil.which(CROSS + "gcc") is None:
        pytest.skip(NO_TOOLCHAIN)
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    out = tmp_path_factory.mktemp("fw_build")
    res = subprocess.run(["make", "-C", str(FW), "board-test-elf", f"BUILD={out}"],
                         capture_output=True, text=True, timeout=600)
    log = res.stdout + res.stderr
    assert res.returncode == 0, log
    return out, log


@pytest.fixture(scope="module")
def elf(build):
    out, _ = build
    path = out / "board_selftest.elf"
    assert path.is_file()
    return ToolsElf(path)


def run(*args):
    res = subprocess.run(list(args), capture_output=True, text=True, check=True)
    return res.stdout


class ToolsElf:
    """The ELF as the toolchain's binutils (readelf, nm, objcopy) show it."""

    def __init__(self, path):
        self.path = path
        self.sections = {}  # name -> (addr, size, type, flags)
        for line in run(CROSS + "readelf", "-S", "-W", str(path)).splitlines():
            m = re.match(r"\s*\[\s*\d+\]\s+(\S+)\s+(\S+)\s+([0-9a-f]{8})\s+[0-9a-f]+\s+([0-9a-f]+)"
                         r"\s+[0-9a-f]+\s+([A-Za-z]*)", line)
            if m:
                name, typ, addr, size, flags = m.groups()
                self.sections[name] = (int(addr, 16), int(size, 16), typ, flags)
        self.symbols = {}   # name -> (value, nm type letter)
        for line in run(CROSS + "nm", str(path)).splitlines():
            parts = line.split()
            if len(parts) == 3:
                self.symbols[parts[2]] = (int(parts[0], 16), parts[1])
        header = run(CROSS + "readelf", "-h", "-l", "-W", str(path))
        self.entry = int(re.search(r"Entry point address:\s+0x([0-9a-f]+)", header).group(1), 16)
        self.loads = []     # (vaddr, paddr, filesz, memsz)
        for m in re.finditer(r"^\s*LOAD\s+0x[0-9a-f]+\s+0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+"
                             r"0x([0-9a-f]+)\s+0x([0-9a-f]+)", header, re.M):
            self.loads.append(tuple(int(g, 16) for g in m.groups()))
        self.attributes = run(CROSS + "readelf", "-A", str(path))

    def vector_words(self, tmp_path):
        binfile = tmp_path / "isr_vector.bin"
        run(CROSS + "objcopy", "-O", "binary", "--only-section=.isr_vector", str(self.path),
            str(binfile))
        data = binfile.read_bytes()
        return [int.from_bytes(data[i:i + 4], "little") for i in range(0, len(data), 4)]

    def sym(self, name):
        assert name in self.symbols, f"{name} not in the ELF"
        return self.symbols[name][0]


def config_value(name):
    # the bring-up default (a number), not the application build's APP_* from the profile
    m = re.search(rf"^#define\s+{name}\s+(\d\w*)", CONFIG_H.read_text(), re.M)
    assert m, name
    return int(m.group(1).rstrip("uU"), 0)


def in_range(addr, region, size=0):
    return region[0] <= addr and addr + size <= region[1]


# --------------------------------------------------------------------------------------------
# Build output
# --------------------------------------------------------------------------------------------
def test_build_has_no_warnings(build):
    _, log = build
    # Diagnostics read "file:line: warning: ..." (compiler) or "ld: warning: ..." (linker).
    assert not re.search(r"warning:", log, re.I), log


def test_objects_built(build):
    out, _ = build
    for name in BOARD_OBJECTS + ["selftest_main"]:
        assert (out / "board" / f"{name}.o").is_file(), name
    assert (out / "app" / "ms5837.o").is_file()
    assert (out / "board_selftest.map").is_file()


def test_size_printed(build):
    _, log = build
    m = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+\S*board_selftest\.elf", log, re.M)
    assert m, log
    text, data, bss = (int(g) for g in m.groups())
    assert 0 < text < 64 * 1024
    assert text + data <= FLASH[1] - FLASH[0]
    assert data + bss <= SRAM[1] - SRAM[0]


# --------------------------------------------------------------------------------------------
# Vector table
# --------------------------------------------------------------------------------------------
def test_vector_table_at_flash_start(elf, tmp_path):
    addr, size, _, _ = elf.sections[".isr_vector"]
    assert addr == FLASH[0]
    assert size == 4 * VECTOR_ENTRIES
    assert elf.sym("vector_table") == FLASH[0]
    words = elf.vector_words(tmp_path)
    assert len(words) == VECTOR_ENTRIES

    sp = words[0]
    assert SRAM[0] < sp <= SRAM[1]
    assert sp % 8 == 0
    assert sp == elf.sym("_estack")

    reset = words[1]
    assert reset & 1 == 1, "reset vector must be a Thumb address"
    assert reset == elf.sym("Reset_Handler") | 1
    assert elf.entry == reset


def test_vector_entries_point_to_handlers(elf, tmp_path):
    words = elf.vector_words(tmp_path)
    default = elf.sym("Default_Handler") | 1
    assert words[15] == elf.sym("SysTick_Handler") | 1 != default

    usart = config_value("BOARD_UART_USART")
    handler = f"USART{usart}_IRQHandler"
    assert elf.symbols[handler][1] == "T", f"{handler} is not the board's (strong) handler"
    assert words[16 + USART_IRQN[usart]] == elf.sym(handler) | 1 != default
    strong = [n for n, (_, t) in elf.symbols.items() if n.endswith("_IRQHandler") and t == "T"]
    assert strong == [handler]

    for i, w in enumerate(words[1:], start=1):
        if i in RESERVED_SLOTS:
            assert w == 0, i
        else:
            assert w & 1 == 1 and in_range(w & ~1, FLASH), (i, hex(w))
    # HardFault and MemManage (the stack guard) have their own handlers: fresh stack, ESC neutral,
    # cause kept, reset (startup.c); NMI is the clock security system's (clock.c)
    for i, name in ((2, "NMI_Handler"), (3, "HardFault_Handler"), (4, "MemManage_Handler")):
        assert words[i] == elf.sym(name) | 1 != default, name


# --------------------------------------------------------------------------------------------
# Memory layout
# --------------------------------------------------------------------------------------------
def test_ram_sections_in_sram(elf):
    for name in (".data", ".bss", ".stack"):
        addr, size, _, _ = elf.sections[name]
        assert in_range(addr, SRAM, size), name
    assert elf.sections[".bss"][2] == "NOBITS"
    # the guard, then the stack the call-graph bound sizes (tests/vboard/test_memory.py checks the bound)
    assert elf.sections[".stack"][1] == 256 + elf.sym("_estack") - elf.sym("__stack_start__") >= 256 + 2048
    for sym in ("_sdata", "_edata", "_sbss", "_ebss", "_estack"):
        assert in_range(elf.sym(sym), SRAM), sym
    assert elf.sym("_sdata") <= elf.sym("_edata") <= elf.sym("_sbss") <= elf.sym("_ebss")
    # The stack sits below .data: an overflow leaves SRAM instead of overwriting variables.
    assert elf.sym("_estack") <= elf.sym("_sdata")


def test_data_loaded_from_flash(elf):
    addr, size, _, _ = elf.sections[".data"]
    sidata = elf.sym("_sidata")
    assert in_range(sidata, FLASH, size)
    assert sidata >= elf.sections[".rodata"][0] + elf.sections[".rodata"][1]
    if size:
        seg = [s for s in elf.loads if s[0] == addr]
        assert seg and seg[0][1] == sidata, elf.loads


def test_code_in_flash(elf):
    for name in (".isr_vector", ".text", ".rodata"):
        addr, size, _, _ = elf.sections[name]
        assert in_range(addr, FLASH, size), name
    for name, (value, kind) in elf.symbols.items():
        if kind in "Tt":
            assert in_range(value, FLASH), name


# --------------------------------------------------------------------------------------------
# ABI and what got linked
# --------------------------------------------------------------------------------------------
def test_hard_float_abi(elf):
    assert "Tag_ABI_VFP_args: VFP registers" in elf.attributes
    assert "Tag_FP_arch: VFPv4-D16" in elf.attributes
    assert "Tag_CPU_arch: v7E-M" in elf.attributes
    assert "Tag_CPU_arch_profile: Microcontroller" in elf.attributes


def test_no_soft_float_helpers(elf):
    soft = sorted(n for n in elf.symbols if SOFT_FLOAT.match(n))
    assert soft == [], soft
    # The pattern itself recognises the helpers it is meant to find.
    for name in ("__aeabi_dadd", "__aeabi_fmul", "__aeabi_i2d", "__aeabi_ul2f", "__aeabi_d2iz",
                 "__adddf3", "__extendsfdf2", "__aeabi_dcmplt"):
        assert SOFT_FLOAT.match(name), name


def test_no_heap_or_stdio(elf):
    bad = sorted(n for n in elf.symbols if FORBIDDEN.match(n))
    assert bad == [], bad
    assert "end" not in elf.symbols and "_end" not in elf.symbols   # no heap start for sbrk


def test_pyelftools_agrees(elf, tmp_path):
    """With pyelftools installed, its reading of the ELF agrees with the binutils one."""
    elftools = pytest.importorskip("elftools.elf.elffile")
    with open(elf.path, "rb") as f:
        ef = elftools.ELFFile(f)
        assert ef["e_machine"] == "EM_ARM"
        assert ef["e_entry"] == elf.entry
        sec = ef.get_section_by_name(".isr_vector")
        assert sec["sh_addr"] == FLASH[0]
        data = sec.data()
        words = [int.from_bytes(data[i:i + 4], "little") for i in range(0, len(data), 4)]
        assert words == elf.vector_words(tmp_path)
        symtab = ef.get_section_by_name(".symtab")
        for name in ("Reset_Handler", "_estack", "Default_Handler", "SysTick_Handler"):
            (s,) = symtab.get_symbol_by_name(name)
            assert s["st_value"] & ~1 == elf.sym(name) & ~1, name
        for name in (".data", ".bss"):
            s = ef.get_section_by_name(name)
            assert in_range(s["sh_addr"], SRAM, s["sh_size"]), name


# --------------------------------------------------------------------------------------------
# Missing toolchain: one line saying how to install it, non-zero exit (runs without the toolchain)
# --------------------------------------------------------------------------------------------
@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
def test_missing_toolchain_message(tmp_path):
    res = subprocess.run(["make", "-s", "-C", str(FW), "board", f"BUILD={tmp_path}",
                          "CROSS=/nonexistent/arm-none-eabi-"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "nonexistent/arm-none-eabi-gcc not found" in lines[0]
    assert INSTALL_HINT in lines[0]
    assert not any(tmp_path.rglob("*.o"))


# --------------------------------------------------------------------------------------------
# Emulated bring-up (unicorn, when installed): the self-test ELF runs on an emulated Cortex-M4
# against a small register model of the STM32F429 (ready flags follow their enable bits, the
# microsecond timer advances 1 us per read, an I2C slave answers at 0x76). Unicorn delivers no
# interrupts, so interrupt handlers are called like functions.
# --------------------------------------------------------------------------------------------
RCC_CR, RCC_PLLCFGR, RCC_CFGR = 0x40023800, 0x40023804, 0x40023808
PWR_CR, PWR_CSR, FLASH_ACR = 0x40007000, 0x40007004, 0x40023C00
TIM3, TIM5, USART1, I2C1, IWDG = 0x40000400, 0x40000C00, 0x40011000, 0x40005400, 0x40003000
SCRATCH = 0x2002F000          # top of SRAM, far above the self-test's .bss
RETURN = 0x080F0000           # an address in flash where a called function "returns"
MS5837 = 0x76
# board_diag_t in board.h, in order (every field one 32-bit word; pwm_us is a uint16_t in its own word)
DIAG_FIELDS = ["clock_status", "init_errors", "reset_flags", "watchdog_resets", "pwm_us", "pwm_clamped",
               "uart_tx_dropped", "uart_rx_dropped", "uart_rx_errors", "i2c_nack",
               "i2c_timeout", "i2c_bus_error", "i2c_recoveries", "uart_tx_frames_dropped", "pwm_held",
               "fault_cause", "fault_resets", "fault_cfsr"]


class Stm32Model:
    """Registers as plain memory, except the flags and data paths the board code waits on."""

    def __init__(self, hse_ok=True, slave_stuck=False):
        # reset values; FLASH_OPTCR as loaded from unprogrammed option bytes (WDG_SW = 1: software watchdog)
        self.regs = {RCC_CR: 0x83, RCC_PLLCFGR: 0x24003010, PWR_CR: 0xC000, 0x40023C14: 0x0FFFAAED}
        self.hse_ok = hse_ok
        self.slave_stuck = slave_stuck
        self.us = 0
        self.reloads = 0
        self.stop_after_reloads = None
        self.uart_tx = []
        self.uart_rx = []
        self.i2c = {"phase": "idle", "sb": False, "addr": False, "af": False, "read": False,
                    "n": 0, "tx": [], "stops": 0}

    def read(self, addr):
        reg = self.regs.get(addr & ~3, 0)
        if addr == RCC_CR:
            reg |= (2 if reg & 1 else 0) | ((1 << 17) if reg & (1 << 16) and self.hse_ok else 0)
            return reg | ((1 << 25) if reg & (1 << 24) else 0)
        if addr == RCC_CFGR:
            return (reg & ~0xC) | ((reg & 3) << 2)                 # SWS follows SW
        if addr == PWR_CSR:
            return self.regs.get(PWR_CR, 0) & (3 << 16)            # ODRDY/ODSWRDY follow ODEN/ODSWEN
        if addr == TIM5 + 0x24:
            self.us = (self.us + 1) & 0xFFFFFFFF
            return self.us
        if 0x40020000 <= addr < 0x40022C00 and addr & 0x3FF == 0x10:
            return 0xFFFF                                          # GPIO IDR: lines high
        if addr == IWDG + 0x0C:
            return 0
        if addr == USART1:
            return 0x80 | (0x20 if self.uart_rx else 0)            # TXE, RXNE
        if addr == USART1 + 4:
            return self.uart_rx.pop(0) if self.uart_rx else 0
        if I2C1 <= addr < I2C1 + 0x28:
            return self.i2c_read(addr - I2C1, reg)
        return reg

    def i2c_read(self, off, reg):
        s = self.i2c
        if off == 0x14:
            return ((1 if s["sb"] else 0) | (2 if s["addr"] else 0) | (0x400 if s["af"] else 0)
                    | (0x84 if s["phase"] == "tx" else 0)
                    | (0x44 if s["phase"] == "rx" or s["phase"] == "rx_stop" else 0))
        if off == 0x18:                                            # SR2 read clears ADDR
            if s["addr"]:
                s["addr"] = False
                s["phase"] = "rx" if s["read"] else "tx"
            return 0
        if off == 0x10 and s["phase"] in ("rx", "rx_stop"):
            if s["phase"] == "rx_stop":
                s["pending"] -= 1
                if s["pending"] == 0:
                    s["phase"] = "idle"
            s["n"] += 1
            return (0x10 + s["n"]) & 0xFF
        return reg

    def write(self, addr, size, value):
        if I2C1 <= addr < I2C1 + 0x28:
            return self.i2c_write(addr - I2C1, value)
        if addr == IWDG and value == 0xAAAA:
            self.reloads += 1
        if addr == USART1 + 4:
            self.uart_tx.append(value & 0xFF)
        if size == 1:
            word, shift = addr & ~3, (addr & 3) * 8
            self.regs[word] = (self.regs.get(word, 0) & ~(0xFF << shift)) | (value << shift)
        else:
            self.regs[addr] = value

    def i2c_write(self, off, value):
        s = self.i2c
        if off == 0x00:
            if value & (1 << 8):                                   # START
                s.update(sb=True, phase="addr", n=0)
                value &= ~(1 << 8)
            if value & (1 << 9):                                   # STOP
                # While receiving, the bytes in DR and the shift register are still read out.
                s.update(phase="rx_stop", pending=2) if s["phase"] == "rx" else s.update(phase="idle")
                s["stops"] += 1
                value &= ~(1 << 9)
            self.regs[I2C1] = value
        elif off == 0x10 and s["phase"] == "addr":
            s["sb"] = False
            if value >> 1 == MS5837 and not self.slave_stuck:
                s.update(addr=True, read=bool(value & 1))
            elif value >> 1 != MS5837:
                s["af"] = True
        elif off == 0x10 and s["phase"] == "tx":
            s["tx"].append(value)
        elif off == 0x14:
            if not value & 0x400:
                s["af"] = False
        else:
            self.regs[I2C1 + off] = value


class EmulatedBoard:
    def __init__(self, elf, tmp_path, **model_args):
        uc_mod = pytest.importorskip("unicorn")
        from unicorn import arm_const
        self.arm = arm_const
        self.elf = elf
        image = tmp_path / "image.bin"
        run(CROSS + "objcopy", "-O", "binary", str(elf.path), str(image))
        self.model = Stm32Model(**model_args)
        uc = uc_mod.Uc(uc_mod.UC_ARCH_ARM, uc_mod.UC_MODE_THUMB | uc_mod.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(arm_const.UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(FLASH[0], FLASH[1] - FLASH[0])
        uc.mem_write(FLASH[0], image.read_bytes())
        uc.mem_map(SRAM[0], SRAM[1] - SRAM[0])
        uc.mem_map(0x10000000, 64 * 1024)         # CCM data RAM: the reset record (board.c)

        def rd(_uc, off, _size, base):
            return self.model.read(base + off)

        def wr(_uc, off, size, value, base):
            self.model.write(base + off, size, value)
            limit = self.model.stop_after_reloads
            if limit is not None and self.model.reloads >= limit:
                _uc.emu_stop()

        for base, size in [(0x40000000, 0x8000), (0x40010000, 0x8000), (0x40020000, 0x4000),
                           (0xE0000000, 0x100000)]:
            uc.mmio_map(base, size, rd, base, wr, base)
        self.uc = uc

    def boot(self, reloads=3):
        """Reset and run until the superloop has refreshed the watchdog `reloads` times."""
        self.model.stop_after_reloads = reloads
        self.uc.reg_write(self.arm.UC_ARM_REG_SP, self.elf.sym("_estack"))
        self.uc.emu_start(self.elf.sym("Reset_Handler") | 1, 0, count=50_000_000)
        self.model.stop_after_reloads = None
        assert self.model.reloads >= reloads, "the self-test did not reach its loop"

    def call(self, name, *args):
        for reg, value in zip((self.arm.UC_ARM_REG_R0, self.arm.UC_ARM_REG_R1,
                               self.arm.UC_ARM_REG_R2, self.arm.UC_ARM_REG_R3), args):
            self.uc.reg_write(reg, value)
        self.uc.reg_write(self.arm.UC_ARM_REG_SP, self.elf.sym("_estack"))
        self.uc.reg_write(self.arm.UC_ARM_REG_LR, RETURN | 1)
        self.uc.emu_start(self.elf.sym(name) | 1, RETURN, count=20_000_000)
        assert self.uc.reg_read(self.arm.UC_ARM_REG_PC) == RETURN, f"{name} did not return"
        return self.uc.reg_read(self.arm.UC_ARM_REG_R0)

    def reg(self, addr):
        return self.model.regs.get(addr, 0)

    def diag(self):
        raw = bytes(self.uc.mem_read(self.elf.sym("g_board_diag"), 4 * len(DIAG_FIELDS)))
        words = [int.from_bytes(raw[i:i + 4], "little", signed=(i == 0)) for i in range(0, len(raw), 4)]
        words[DIAG_FIELDS.index("pwm_us")] &= 0xFFFF
        return dict(zip(DIAG_FIELDS, words))


@pytest.fixture
def board(elf, tmp_path):
    b = EmulatedBoard(elf, tmp_path)
    b.boot()
    return b


def test_emulated_bringup_registers(board):
    """After board_init: the register values docs/firmware.md and docs/sources.md (STM32F429) give."""
    pll_fields = 0x3F | (0x1FF << 6) | (3 << 16) | (1 << 22) | (0xF << 24)
    assert board.reg(RCC_PLLCFGR) == (0x24003010 & ~pll_fields) | 8 | (360 << 6) | (1 << 22) | (8 << 24)
    assert board.reg(RCC_CFGR) == 2 | (0b101 << 10) | (0b100 << 13)          # PLL, AHB/1, APB1/4, APB2/2
    assert board.reg(FLASH_ACR) == 5 | (1 << 8) | (1 << 9) | (1 << 10)       # 5 WS, prefetch, I/D caches
    assert board.reg(PWR_CR) & 0x3C000 == 0x3C000                            # VOS scale 1, ODEN, ODSWEN
    assert board.diag()["clock_status"] == 0
    assert board.diag()["init_errors"] == 0
    # ESC PWM: TIM3, 1 us tick, 50 Hz, CH1 PWM mode 1 with preload, neutral.
    assert (board.reg(TIM3 + 0x28), board.reg(TIM3 + 0x2C), board.reg(TIM3 + 0x34)) == (89, 19999, 1500)
    assert board.reg(TIM3 + 0x18) == (0b110 << 4) | (1 << 3)
    assert board.reg(TIM3 + 0x20) == 1 and board.reg(TIM3) == 0x81           # CC1E; ARPE | CEN
    # Microsecond clock: TIM5 free-running at 1 MHz over 32 bits.
    assert (board.reg(TIM5 + 0x28), board.reg(TIM5 + 0x2C), board.reg(TIM5)) == (89, 0xFFFFFFFF, 1)
    # USART1 9600 baud from 90 MHz, UE | TE | RE | RXNEIE (+ TXEIE: the banner is queued).
    assert board.reg(USART1 + 8) == 0x249F
    assert board.reg(USART1 + 0xC) & ~0x80 == 0x202C
    # I2C1 at 100 kHz from 45 MHz.
    assert (board.reg(I2C1 + 4), board.reg(I2C1 + 0x1C), board.reg(I2C1 + 0x20)) == (45, 225, 46)
    assert board.reg(I2C1) & 1 == 1
    # IWDG 500 ms: PR 0, RLR 3999; SysTick 1 kHz from 180 MHz; NVIC USART1 (IRQ 37) on.
    assert (board.reg(IWDG + 4), board.reg(IWDG + 8)) == (0, 3999)
    assert board.reg(0xE000E014) == 179_999 and board.reg(0xE000E010) == 7
    assert board.reg(0xE000E104) == 1 << 5
    assert board.reg(0xE000ED88) == 0xF << 20 and board.reg(0xE000ED08) == FLASH[0]
    # Pins: PA6 AF2 (PWM), PA9/PA10 AF7 (USART1), PB8/PB9 AF4 open-drain (I2C1).
    gpioa, gpiob = 0x40020000, 0x40020400
    assert (board.reg(gpioa) >> 12) & 3 == 2 and (board.reg(gpioa + 0x20) >> 24) & 0xF == 2
    assert (board.reg(gpioa) >> 18) & 0xF == 0b1010 and board.reg(gpioa + 0x24) & 0xFF0 == 0x770
    assert (board.reg(gpiob) >> 16) & 0xF == 0b1010 and board.reg(gpiob + 0x24) & 0xFF == 0x44
    assert board.reg(gpiob + 4) & 0x300 == 0x300


def test_emulated_clock_fallback(elf, tmp_path):
    """HSE never ready: the bounded wait ends, the board runs on HSI 16 MHz and every
    peripheral is set up for 16 MHz."""
    b = EmulatedBoard(elf, tmp_path, hse_ok=False)
    b.boot()
    assert b.diag()["clock_status"] == -2                                   # BOARD_CLOCK_FALLBACK_HSE
    assert b.reg(RCC_CFGR) & 0xFFF3 == 0 and b.reg(RCC_CR) & (1 << 16) == 0
    # TIM5 (micros) divides by 17, not 16: on HSI the time base counts slow, never fast (systick.c)
    assert (b.reg(TIM3 + 0x28), b.reg(TIM5 + 0x28), b.reg(0xE000E014)) == (15, 16, 15_999)
    # on HSI the ESC pin stays a GPIO output driven low (no pulses), and the clock is an init error
    assert (b.reg(0x40020000) >> 12) & 3 == 1 and b.diag()["init_errors"] & (1 << 6)
    assert b.reg(USART1 + 8) == 1667
    assert (b.reg(I2C1 + 4), b.reg(I2C1 + 0x1C), b.reg(I2C1 + 0x20)) == (16, 80, 17)


def test_emulated_i2c_transfers(board):
    ctx = board.elf.sym("s_i2c")
    board.uc.mem_write(SCRATCH, bytes([0xA0, 0x1E]))
    stops = board.model.i2c["stops"]
    assert board.call("board_i2c_write", ctx, MS5837, SCRATCH, 2) == 0      # e.g. PROM read cmd
    assert board.model.i2c["tx"] == [0xA0, 0x1E] and board.model.i2c["stops"] == stops + 1
    for n in (1, 2, 3, 7):
        board.uc.mem_write(SCRATCH, bytes(8))
        stops = board.model.i2c["stops"]
        assert board.call("board_i2c_read", ctx, MS5837, SCRATCH, n) == 0, n
        assert bytes(board.uc.mem_read(SCRATCH, n)) == bytes(0x11 + i for i in range(n)), n
        assert bytes(board.uc.mem_read(SCRATCH + n, 1)) == b"\0", n   # nothing beyond n
        assert board.model.i2c["stops"] == stops + 1, n
        assert board.reg(I2C1) & 0xC00 == 0                          # ACK, POS left off
    # Address not acknowledged: ABC_BUS_ENACK (-1), STOP sent, AF cleared, counted.
    assert board.call("board_i2c_read", ctx, 0x77, SCRATCH, 3) == 0xFFFFFFFF
    assert board.model.i2c["af"] is False and board.model.i2c["phase"] == "idle"
    assert board.diag()["i2c_nack"] == 1
    # Bad arguments: ABC_BUS_EBUS (-3) without bus traffic.
    assert board.call("board_i2c_write", ctx, MS5837, SCRATCH, 0) == 0xFFFFFFFD
    assert board.call("board_i2c_read", 0, MS5837, SCRATCH, 1) == 0xFFFFFFFD


def test_emulated_i2c_timeout_recovers(elf, tmp_path):
    """A slave that never answers: ABC_BUS_ETIMEOUT (-2) within the flag bound, then a bus
    recovery (SCL pulses, STOP, peripheral reset and re-init)."""
    b = EmulatedBoard(elf, tmp_path, slave_stuck=True)
    b.boot()
    recoveries = b.diag()["i2c_recoveries"]
    t0 = b.model.us
    assert b.call("board_i2c_read", b.elf.sym("s_i2c"), MS5837, SCRATCH, 3) == 0xFFFFFFFE
    d = b.diag()
    assert d["i2c_timeout"] == 1 and d["i2c_recoveries"] == recoveries + 1
    assert b.model.us - t0 >= 2000                                           # BOARD_I2C_FLAG_TIMEOUT_US
    assert (b.reg(I2C1 + 0x1C), b.reg(I2C1 + 0x20), b.reg(I2C1) & 1) == (225, 46, 1)


def test_emulated_uart_rings(board):
    irq = f"USART{config_value('BOARD_UART_USART')}_IRQHandler"
    # Drain what the self-test queued at start, one TXE interrupt per byte.
    while board.reg(USART1 + 0xC) & 0x80:
        board.call(irq)
    assert bytes(board.model.uart_tx).startswith(b"\r\nabc-depth board self-test")
    board.model.uart_tx.clear()
    size = config_value("BOARD_UART_TX_BUF_SIZE")
    payload = bytes(i & 0xFF for i in range(size + 100))
    board.uc.mem_write(SCRATCH, payload)
    # a write that does not fit is dropped whole (never blocks), counted as a frame and as bytes
    assert board.call("board_uart_write", SCRATCH, len(payload)) == 0
    assert board.diag()["uart_tx_dropped"] == len(payload) and board.diag()["uart_tx_frames_dropped"] == 1
    payload = payload[:size - 1]
    assert board.call("board_uart_write", SCRATCH, len(payload)) == size - 1   # one that fits: all of it
    assert board.reg(USART1 + 0xC) & 0x80                                     # TXEIE on
    for _ in range(size + 5):
        board.call(irq)
        if not board.reg(USART1 + 0xC) & 0x80:
            break
    assert bytes(board.model.uart_tx) == payload
    assert not board.reg(USART1 + 0xC) & 0x80                                 # TXEIE off when empty
    # Receive: each RXNE interrupt moves one byte into the ring; board_uart_read drains it.
    board.model.uart_rx = list(b"depth 0.65")
    for _ in range(10):
        board.call(irq)
    assert board.call("board_uart_read", SCRATCH, 4) == 4
    assert bytes(board.uc.mem_read(SCRATCH, 4)) == b"dept"
    assert board.call("board_uart_read", SCRATCH, 64) == 6
    assert bytes(board.uc.mem_read(SCRATCH, 6)) == b"h 0.65"
    assert board.call("board_uart_read", SCRATCH, 64) == 0


def test_emulated_pwm_clamp_and_failsafe(board):
    lo, hi = config_value("BOARD_PWM_MIN_US"), config_value("BOARD_PWM_MAX_US")
    clamped = board.diag()["pwm_clamped"]
    for ask, want in [(1500, 1500), (lo, lo), (hi, hi), (lo - 1, lo), (hi + 1, hi), (0, lo),
                      (65535, hi), (1480, 1480)]:
        assert board.call("board_pwm_write_us", ask) == want
        assert board.reg(TIM3 + 0x34) == want
    assert board.diag()["pwm_clamped"] == clamped + 4
    # A fault lands in Default_Handler: the ESC goes to neutral and the core spins (watchdog).
    board.call("board_pwm_write_us", hi)
    board.uc.emu_start(board.elf.sym("HardFault_Handler") | 1, 0, count=10_000)
    assert board.reg(TIM3 + 0x34) == 1500
