"""Cross build of the STM32F429 board layer (firmware_stm32/Makefile) and checks of the ELF.

Runs `make -C firmware_stm32 board-test-elf BUILD=<tmp>` with arm-none-eabi-gcc (skipped with
the install line when the cross compiler is absent), then reads the self-test ELF, with
pyelftools when it is installed and with the binutils of the toolchain in any case:

* a build without a single warning, every board object and the MS5837 driver object made;
* the vector table at 0x08000000: initial SP inside SRAM (8-byte aligned, = _estack), a Thumb
  reset vector equal to Reset_Handler | 1 and to the ELF entry, SysTick and the USART IRQ
  entries on the board's handlers, every other entry a Thumb address in flash or a reserved 0;
* .data, .bss and the stack in SRAM, .data loaded from flash;
* hard-float ABI attributes; no soft-float helpers, no heap, no stdio linked in;
* with unicorn and pyelftools, the self-test running on the virtual board (host/vboard): the registers
  board_init sets up, the HSI fallback, I2C transfers and a timeout with recovery, the UART rings, the
  PWM clamp and the fault path.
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
# The self-test on the virtual board (host/vboard, with unicorn and pyelftools): the ELF built above runs
# unchanged on the STM32F429 model the application's tests use (docs/virtual_board.md): the clock tree,
# timers, I2C1 with the MS5837 model behind it, USART1 at its baud with real interrupts, the IWDG, the MPU.
# The tests read registers and RAM and call the board's functions as a debugger does over SWD
# (VirtualBoard.peek, .call, .park); g_board_diag is read through the ELF's DWARF layout of board_diag_t.
# --------------------------------------------------------------------------------------------
RCC_CR, RCC_PLLCFGR, RCC_CFGR = 0x40023800, 0x40023804, 0x40023808
PWR_CR, FLASH_ACR, FLASH_OPTCR, RCC_APB2ENR = 0x40007000, 0x40023C00, 0x40023C14, 0x40023844
TIM3, TIM5, USART1, I2C1, IWDG = 0x40000400, 0x40000C00, 0x40011000, 0x40005400, 0x40003000
GPIOA, GPIOB = 0x40020000, 0x40020400
SCRATCH = 0x2002F000          # top of SRAM, far above the self-test's .bss (VirtualBoard checks _ebss)
MS5837 = 0x76
BUS_OK, BUS_ENACK, BUS_ETIMEOUT, BUS_EBUS = 0, 0xFFFFFFFF, 0xFFFFFFFE, 0xFFFFFFFD   # abc_bus.h, as r0 words
BOARD_FAULT_HARD = 2          # board.h
BANNER = b"\r\nabc-depth board self-test (not the application)\r\n"


@pytest.fixture
def vboard(build):
    """A factory of virtual boards running the self-test ELF, each booted into the self-test's superloop."""
    pytest.importorskip("unicorn")
    pytest.importorskip("elftools")
    from host.vboard.board import VirtualBoard

    out, _ = build

    def make(**board_args):
        b = VirtualBoard(out / "board_selftest.elf", **board_args)
        boot(b)
        return b
    return make


def boot(b):
    """Run until the superloop has refreshed the watchdog three times (board_init done; without a crystal
    after the bounded HSE wait, BOARD_CLOCK_WAIT_LOOPS polls on HSI)."""
    n = b.iwdg.reloads
    b.wait_for(lambda: b.iwdg.reloads >= n + 3, 2_000_000, "the self-test's superloop")


def idle(b, done, max_us, what):
    """Let the interrupts work until done(): the thread parked in WFI (fast to emulate), in slices of 100 ms of
    board time with one pass of the superloop between them (it refreshes the watchdog; 340 ms at the fastest
    LSI). Only for phases where the loop's own work (echo, a report each second) does not interfere."""
    t_end = b.t_us + max_us
    while not done():
        if b.t_us >= t_end:
            raise AssertionError(f"{what}: not within {max_us:g} us of board time")
        t_slice = min(t_end, b.t_us + 100_000)
        b.park(lambda: done() or b.t_us >= t_slice, max_us, what)
        n = b.iwdg.reloads
        b.wait_for(lambda: b.iwdg.reloads > n, 10_000, "a pass of the superloop")


def poke(b, addr, data):
    b.m.uc.mem_write(addr, bytes(data))


def mem(b, addr, n):
    return bytes(b.m.uc.mem_read(addr, n))


@pytest.fixture
def board(vboard):
    return vboard()


def test_emulated_bringup_registers(board):
    """After board_init: the register values docs/firmware.md and docs/sources.md (STM32F429) give."""
    b = board
    pll_fields = 0x3F | (0x1FF << 6) | (3 << 16) | (1 << 22) | (0xF << 24)
    assert b.peek(RCC_PLLCFGR) == (0x24003010 & ~pll_fields) | 8 | (360 << 6) | (1 << 22) | (8 << 24)
    # SW = SWS = PLL, AHB/1, APB1/4, APB2/2; RTCPRE 31 as the crystal check left it (clock.c, HSE_RTC unused)
    assert b.peek(RCC_CFGR) == 2 | (2 << 2) | (0b101 << 10) | (0b100 << 13) | (31 << 16)
    assert b.peek(RCC_APB2ENR) & (1 << 18) == 0                              # TIM11 off again after the check
    assert b.peek(FLASH_ACR) == 5 | (1 << 8) | (1 << 9) | (1 << 10)          # 5 WS, prefetch, I/D caches
    assert b.peek(FLASH_OPTCR) == 0x0FFFAAED & ~0xC                          # BOR level 3 programmed, OPTLOCK set
    assert b.peek(PWR_CR) & 0x3C000 == 0x3C000                               # VOS scale 1, ODEN, ODSWEN
    assert b.board_diag()["clock_status"] == 0
    assert b.board_diag()["init_errors"] == 0
    assert b.rcc.tree()["sysclk_hz"] == 180_000_000
    # ESC PWM: TIM3, 1 us tick, 50 Hz, CH1 PWM mode 1 with preload, neutral.
    assert (b.peek(TIM3 + 0x28), b.peek(TIM3 + 0x2C), b.peek(TIM3 + 0x34)) == (89, 19999, 1500)
    assert b.peek(TIM3 + 0x18) == (0b110 << 4) | (1 << 3)
    assert b.peek(TIM3 + 0x20) == 1 and b.peek(TIM3) == 0x81                 # CC1E; ARPE | CEN
    # Microsecond clock: TIM5 free-running at 1 MHz over 32 bits.
    assert (b.peek(TIM5 + 0x28), b.peek(TIM5 + 0x2C), b.peek(TIM5)) == (89, 0xFFFFFFFF, 1)
    # USART1 9600 baud from 90 MHz, UE | TE | RE | RXNEIE (+ TXEIE while the banner is queued).
    assert b.peek(USART1 + 8) == 0x249F
    assert b.peek(USART1 + 0xC) & ~0x80 == 0x202C
    # I2C1 at 100 kHz from 45 MHz.
    assert (b.peek(I2C1 + 4), b.peek(I2C1 + 0x1C), b.peek(I2C1 + 0x20)) == (45, 225, 46)
    assert b.peek(I2C1) & 1 == 1
    # IWDG 500 ms: PR 0, RLR 3999; SysTick 1 kHz from 180 MHz; NVIC USART1 (IRQ 37) on.
    assert (b.peek(IWDG + 4), b.peek(IWDG + 8)) == (0, 3999)
    assert b.peek(0xE000E014) == 179_999 and b.peek(0xE000E010) & ~(1 << 16) == 7   # COUNTFLAG aside
    assert b.peek(0xE000E104) == 1 << 5
    assert b.peek(0xE000ED88) == 0xF << 20 and b.peek(0xE000ED08) == FLASH[0]
    # Pins: PA6 AF2 (PWM), PA9/PA10 AF7 (USART1), PB8/PB9 AF4 open-drain (I2C1).
    assert (b.peek(GPIOA) >> 12) & 3 == 2 and (b.peek(GPIOA + 0x20) >> 24) & 0xF == 2
    assert (b.peek(GPIOA) >> 18) & 0xF == 0b1010 and b.peek(GPIOA + 0x24) & 0xFF0 == 0x770
    assert (b.peek(GPIOB) >> 16) & 0xF == 0b1010 and b.peek(GPIOB + 0x24) & 0xFF == 0x44
    assert b.peek(GPIOB + 4) & 0x300 == 0x300
    # nothing the models check was violated (a wrong FREQ/TRISE, too few wait states, a reserved bit...),
    # apart from the fallback path's documented PWR access before its clock is on (clock.c)
    assert [n for n in b.notes() if "clock off" not in n] == []
    # the debugger's access refuses what is not there in one line
    from host.vboard.elf import VBoardError
    with pytest.raises(VBoardError, match="^call no_such_function: no such function in board_selftest.elf$"):
        b.call("no_such_function")
    with pytest.raises(VBoardError, match="^peek 0x40007800: no register model there$"):
        b.peek(0x40007800)


def test_emulated_clock_fallback(vboard):
    """HSE never ready: the bounded wait ends, the board runs on HSI 16 MHz and every
    peripheral is set up for 16 MHz."""
    b = vboard(hse_ok=False)
    assert b.board_diag()["clock_status"] == -2                             # BOARD_CLOCK_FALLBACK_HSE
    assert b.peek(RCC_CFGR) & 0xFFF3 == 0 and b.peek(RCC_CR) & (1 << 16) == 0
    assert b.rcc.tree()["sysclk_hz"] == 16_000_000
    # TIM5 (micros) divides by 17, not 16: on HSI the time base counts slow, never fast (systick.c)
    assert (b.peek(TIM3 + 0x28), b.peek(TIM5 + 0x28), b.peek(0xE000E014)) == (15, 16, 15_999)
    # on HSI the ESC pin stays a GPIO output driven low (no pulses), and the clock is an init error
    assert (b.peek(GPIOA) >> 12) & 3 == 1 and b.board_diag()["init_errors"] & (1 << 6)
    assert b.tim[3].output() is None and b.gpio[0].level(6) == 0
    assert b.peek(USART1 + 8) == 1667
    assert (b.peek(I2C1 + 4), b.peek(I2C1 + 0x1C), b.peek(I2C1 + 0x20)) == (16, 80, 17)


def test_emulated_i2c_transfers(board):
    """board_i2c_write and board_i2c_read against the MS5837 model on I2C1: bytes in order, reads of 1, 2, 3
    and 7 bytes (the 1-, 2- and N-byte procedures of RM0090 27.3.3) with exactly n bytes stored, one STOP
    per transfer, ACK/POS left off; a NACKed address, and bad arguments without bus traffic."""
    from host.ms5837_model import ms5837_timing

    b = board
    ctx, i2c, sensor = b.image.sym("s_i2c"), b.i2c, b.sensor
    # two commands in one write: the PROM reads of word 2, then word 1 (the sensor keeps the last)
    poke(b, SCRATCH, [0xA4, 0xA2])
    stops, n_log = i2c.stops, len(sensor.log)
    assert b.call("board_i2c_write", ctx, MS5837, SCRATCH, 2) == BUS_OK
    assert [cmd for _, op, cmd in sensor.log[n_log:]] == [0xA4, 0xA2] and i2c.stops == stops + 1
    d1 = 0x5A3C96                                        # the next pressure conversion's 24 bits
    sensor.d1_override = d1
    for n, cmd, data in [(2, 0xA2, sensor.prom[1].to_bytes(2, "big")), (1, 0xA8, sensor.prom[4].to_bytes(2, "big")),
                         (3, 0x00, d1.to_bytes(3, "big")), (7, 0x00, d1.to_bytes(3, "big"))]:
        if cmd == 0x00:                                  # D1 at OSR 256, then the ADC read command
            poke(b, SCRATCH, [0x40])
            assert b.call("board_i2c_write", ctx, MS5837, SCRATCH, 1) == BUS_OK
            t_done = b.t_us + ms5837_timing()[0][256]
            b.park(lambda: b.t_us >= t_done, 5_000, "the conversion")
        poke(b, SCRATCH, [cmd])
        assert b.call("board_i2c_write", ctx, MS5837, SCRATCH, 1) == BUS_OK
        poke(b, SCRATCH, bytes(8))
        stops = i2c.stops
        assert b.call("board_i2c_read", ctx, MS5837, SCRATCH, n) == BUS_OK, n
        # the sensor's bytes, then 0xFF for those it does not drive (SDA released)
        assert mem(b, SCRATCH, n) == (data + b"\xff" * 8)[:n], n
        assert mem(b, SCRATCH + n, 1) == b"\0", n        # nothing beyond n
        assert i2c.stops == stops + 1 and i2c.state == "idle", n
        assert b.peek(I2C1) & 0xC00 == 0, n              # ACK, POS left off
    assert sensor.violations == [] and sensor.early_reads == 0
    # Address not acknowledged: ABC_BUS_ENACK (-1), STOP sent, AF cleared, counted.
    nack = b.board_diag()["i2c_nack"]
    stops = i2c.stops
    assert b.call("board_i2c_read", ctx, 0x77, SCRATCH, 3) == BUS_ENACK
    assert not i2c.sr1 & (1 << 10) and i2c.state == "idle" and i2c.stops == stops + 1
    assert b.board_diag()["i2c_nack"] == nack + 1
    # Bad arguments: ABC_BUS_EBUS (-3) without bus traffic.
    starts = i2c.transfers
    assert b.call("board_i2c_write", ctx, MS5837, SCRATCH, 0) == BUS_EBUS
    assert b.call("board_i2c_read", 0, MS5837, SCRATCH, 1) == BUS_EBUS
    assert i2c.transfers == starts


def test_emulated_i2c_timeout_recovers(board):
    """A slave that never answers (the sensor holds SCL after its address: no ADDR, no AF):
    ABC_BUS_ETIMEOUT (-2) after the flag bound (one wait, not more), then a bus recovery (SCL pulses, STOP,
    peripheral reset and re-init), after which the sensor reads again."""
    b = board
    ctx, flag_us = b.image.sym("s_i2c"), config_value("BOARD_I2C_FLAG_TIMEOUT_US")
    d0 = b.board_diag()
    b.sensor.faults.timeout = 1
    t0 = b.t_us
    assert b.call("board_i2c_read", ctx, MS5837, SCRATCH, 3) == BUS_ETIMEOUT
    dt = b.t_us - t0
    d = b.board_diag()
    assert d["i2c_timeout"] == d0["i2c_timeout"] + 1 and d["i2c_recoveries"] == d0["i2c_recoveries"] + 1
    assert flag_us <= dt <= flag_us + 500, dt                        # BOARD_I2C_FLAG_TIMEOUT_US, + the recovery
    assert (b.peek(I2C1 + 0x1C), b.peek(I2C1 + 0x20), b.peek(I2C1) & 1) == (225, 46, 1)
    poke(b, SCRATCH, [0xA2])
    assert b.call("board_i2c_write", ctx, MS5837, SCRATCH, 1) == BUS_OK
    assert b.call("board_i2c_read", ctx, MS5837, SCRATCH, 2) == BUS_OK
    assert mem(b, SCRATCH, 2) == b.sensor.prom[1].to_bytes(2, "big")


def test_emulated_uart_rings(board):
    """The USART1 rings with the real TXE/RXNE interrupts at 9600 baud: a write that does not fit is dropped
    whole and counted; one that fits leaves in order, and TXEIE goes off when the ring is empty; received
    bytes wait in the RX ring for board_uart_read."""
    b = board
    usart = b.usart
    txeie = lambda: b.peek(USART1 + 0xC) & 0x80              # noqa: E731
    sent = lambda: not txeie() and usart.sr & 0x40             # noqa: E731  ring empty, last frame out (TC)
    # the banner the self-test queued at start leaves through the TXE interrupt, one byte each
    idle(b, sent, 200_000, "the banner")
    assert bytes(usart.tx_bytes) == BANNER
    size = config_value("BOARD_UART_TX_BUF_SIZE")
    payload = bytes(i & 0xFF for i in range(size + 100))
    poke(b, SCRATCH, payload)
    # a write that does not fit is dropped whole (never blocks), counted as a frame and as bytes
    assert b.call("board_uart_write", SCRATCH, len(payload)) == 0
    assert b.board_diag()["uart_tx_dropped"] == len(payload) and b.board_diag()["uart_tx_frames_dropped"] == 1
    payload = payload[:size - 1]
    assert b.call("board_uart_write", SCRATCH, len(payload)) == size - 1   # one that fits: all of it
    assert txeie()                                                        # TXEIE on
    idle(b, sent, 1.2e6 * size * 10 / 9600, "the ring drained")
    assert bytes(usart.tx_bytes[len(BANNER):]) == payload
    assert not txeie()                                                    # TXEIE off when empty
    # Receive: each RXNE interrupt moves one byte into the ring; board_uart_read drains it. The thread is
    # parked meanwhile: the self-test's loop would read (and echo) the bytes itself.
    usart.give(b"depth 0.65")
    b.park(lambda: not usart.rx_queue and not usart.sr & 0x20, 50_000, "the received bytes")
    assert b.call("board_uart_read", SCRATCH, 4) == 4
    assert mem(b, SCRATCH, 4) == b"dept"
    assert b.call("board_uart_read", SCRATCH, 64) == 6
    assert mem(b, SCRATCH, 6) == b"h 0.65"
    assert b.call("board_uart_read", SCRATCH, 64) == 0
    assert b.board_diag()["uart_rx_dropped"] == 0 and usart.rx_overruns == 0


def test_emulated_pwm_clamp_and_failsafe(board):
    """board_pwm_write_us clamps to the band and counts what it clamped; a fault (a store into the MPU stack
    guard with PRIMASK set, escalated to HardFault) sets the ESC to neutral first, lets the pulse in progress
    end, holds the line low and resets; the next boot reports the cause."""
    from host.vboard.elf import VBoardError

    b = board
    lo, hi = config_value("BOARD_PWM_MIN_US"), config_value("BOARD_PWM_MAX_US")
    clamped = b.board_diag()["pwm_clamped"]
    for ask, want in [(1500, 1500), (lo, lo), (hi, hi), (lo - 1, lo), (hi + 1, hi), (0, lo),
                      (65535, hi), (1480, 1480)]:
        assert b.call("board_pwm_write_us", ask) == want
        assert b.peek(TIM3 + 0x34) == want
    assert b.board_diag()["pwm_clamped"] == clamped + 4
    assert b.call("board_pwm_write_us", hi) == hi
    tim3, writes = b.tim[3], []
    b.park(lambda: tim3.sync() or (tim3.output() or (0, 0))[1] == hi, 50_000, "the pulse at the band's top")
    tim3.on_ccr1.append(lambda v: writes.append(v))
    t_fault = b.m.now_ps()
    with pytest.raises(VBoardError, match=r"reset \(software\)"):
        b.call("board_diag", b.image.sym("__stack_guard_start__"), primask=True)
    guard = b.image.sym("__stack_guard_start__")
    assert [a for _, a, _ in b.scs.mpu_faults] == [guard]           # the store the MPU refused
    assert writes[:1] == [1500]                                    # neutral first (board_pwm_failsafe)
    t_reset = b.m.reset_log[-1][0]
    before = [o for t, o in tim3.trace if t_fault <= t < t_reset]
    assert before and before[-1] is None                           # the line held low before the reset
    assert [c for c in tim3.cut_pulses if c[0] >= t_fault] == []   # the pulse in progress was not cut
    boot(b)
    d = b.board_diag()
    assert d["fault_cause"] == BOARD_FAULT_HARD and d["fault_resets"] == 1  # HardFault: escalated, PRIMASK set
    assert d["fault_cfsr"] & 0x82 == 0x82                          # DACCVIOL, MMARVALID (CFSR kept by the handler)
    assert d["reset_flags"] & (1 << 28)                            # SFTRSTF
