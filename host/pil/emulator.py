"""The PIL ELF on an emulated Cortex-M4 (Unicorn): AAPCS calls, instruction counts, stack painting.

The runner loads the ELF into Unicorn (Cortex-M4 model, Thumb, M-class): flash 0x08000000
(1 MB), SRAM 0x20000000 (192 KB), the system control space page 0xE000E000 (plain memory:
Unicorn has no NVIC/SCS model) and a return page at 0x1FFF0000 (the STM32's system memory).
It calls functions under the AAPCS (r0-r3, further words on the stack, lr = the return
address | 1, sp = _estack), counts the instructions each call executes and measures the
stack by painting it.  Counting: a translation-block hook (in C when a host compiler is
there, else in Python) adds the instructions of each block entered, decoded once from the
block's bytes (Thumb-2: 32-bit when the first halfword's top 5 bits are 0b11101/0b11110/
0b11111).  That count includes the instructions an IT makes conditional whose condition
fails (the core issues them as no-ops); UC_HOOK_CODE does not report those, so
call(count="code") runs both and checks block count = code-hook count + IT-skipped ones.
The C hook is pil_hook.c, shipped with this package.
"""
from __future__ import annotations

import functools
import importlib.resources
import os
import shutil
import struct
import subprocess
from pathlib import Path

from .elf import ElfInfo, read_elf
from .errors import PilError

FLASH = (0x08000000, 1024 * 1024)
SRAM = (0x20000000, 192 * 1024)
SCS = (0xE000E000, 0x1000)
RET_PAGE = (0x1FFF0000, 0x1000)
RETURN = RET_PAGE[0] + 0x100           # lr = RETURN | 1; the page holds `b .`
STACK_PATTERN = 0xC5A5E5F5
DEFAULT_LIMIT = 5_000_000              # instructions per call before a call is stopped as runaway


def thumb_insn_count(code: bytes) -> int:
    """Instructions in a run of Thumb-2 code: 32-bit when the first halfword's top 5 bits are
    0b11101, 0b11110 or 0b11111, else 16-bit."""
    i, n, end = 0, 0, len(code) - 1
    while i < end:
        i += 4 if (code[i + 1] >> 3) >= 0b11101 else 2
        n += 1
    return n


def it_shadow(code: bytes, base: int) -> set:
    """Addresses of the instructions that IT instructions in `code` (at `base`) make conditional."""
    out, i, pend = set(), 0, 0
    while i < len(code) - 1:
        hw = code[i] | code[i + 1] << 8
        size = 4 if (hw >> 11) >= 0b11101 else 2
        if pend:
            out.add(base + i)
            pend -= 1
        elif size == 2 and (hw & 0xFF00) == 0xBF00 and (hw & 0xF):
            mask = hw & 0xF                               # IT: 1-4 instructions, the lowest set bit ends it
            pend = 4 - (mask & -mask).bit_length() + 1
        i += size
    return out


# The translation-block hook in C (pil_hook.c, package data): the same decoding as
# thumb_insn_count, on a copy of the flash image, without a Python call per block.
HOOK_C = (importlib.resources.files("host.pil") / "pil_hook.c").read_text()


@functools.cache
def _native_hook_lib():
    """The C block hook as a cffi extension (host.cbuild.build_c: built once with the host compiler;
    its pil_counter_t comes from pil_hook.c itself), or None without a working host compiler."""
    if shutil.which(os.environ.get("CC", "gcc")) is None:
        return None
    from host.cbuild import build_c

    try:
        return build_c("pil_hook", HOOK_C, flags=["-O2", "-std=c99", "-Wall", "-Wextra", "-Werror"])
    except Exception:  # noqa: BLE001 - no Python headers, a compiler that fails: the Python counter then
        return None


class PilMachine:
    """The PIL ELF on an emulated Cortex-M4, with AAPCS calls, instruction counts and stack painting.

    Instruction counts are per translated block: every instruction of a block entered is
    counted, including those an IT instruction makes conditional whose condition fails (the
    core issues them as no-ops; UC_HOOK_CODE does not report those, see call(count="code")).
    counter: "native" (C hook; the default when a host C compiler is there) or "python"."""

    def __init__(self, elf: Path | ElfInfo, counter: str | None = None):
        import unicorn
        from unicorn import arm_const as A

        self.uc_mod, self.A = unicorn, A
        self.elf = elf if isinstance(elf, ElfInfo) else read_elf(Path(elf))
        sym = self.elf.symbols
        for need in ("pil_api", "pil_layout", "pil_state", "_estack", "__stack_start__", "pil_reset"):
            if need not in sym:
                raise PilError(f"{self.elf.path.name}: symbol {need} missing (not a PIL image)")
        uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)     # before any mapping (default is an M33)
        for base, size in (FLASH, SRAM, SCS, RET_PAGE):
            uc.mem_map(base, size)
        uc.mem_write(RETURN, b"\xfe\xe7")                # b . (never executed: emulation stops there)
        flash_end = FLASH[0]
        for paddr, _vaddr, filesz, _memsz, data in self.elf.segments:
            if filesz:
                uc.mem_write(paddr, data[:filesz])       # load image; pil_reset copies .data, clears .bss
                if FLASH[0] <= paddr < FLASH[0] + FLASH[1]:
                    flash_end = max(flash_end, paddr + filesz)
        self.uc = uc
        self.flash_image = bytes(uc.mem_read(FLASH[0], flash_end - FLASH[0]))
        self.estack = sym["_estack"][0]
        self.stack_start = sym["__stack_start__"][0]
        self.stack_size = self.estack - self.stack_start
        self._blocks: dict[int, int] = {}                # (address << 16 | size) -> instructions
        self._count = 0
        self._limit = DEFAULT_LIMIT
        self._hooks: list = []
        self._native = None
        self.mode = None
        self.calls = 0
        self.last_instructions = 0
        self.last_cycles = self.last_cycles_flash = None   # the cycle estimate (host/pil/cycles.py)
        self.last_code_count = None
        self.last_it_skipped = None
        self.counter = counter or ("native" if _native_hook_lib() is not None else "python")
        self._set_mode(self.counter)
        self.api = self._read_api()
        self.call(self.api["reset"])
        self.paint_stack()

    # -- memory --------------------------------------------------------------------------
    def sym(self, name: str) -> int:
        return self.elf.symbols[name][0]

    def read(self, addr: int, n: int) -> bytes:
        return bytes(self.uc.mem_read(addr, n))

    def write(self, addr: int, data: bytes) -> None:
        self.uc.mem_write(addr, bytes(data))

    def words(self, addr: int, n: int) -> tuple:
        return struct.unpack(f"<{n}I", self.read(addr, 4 * n))

    def _read_api(self) -> dict:
        names = ["magic", "batch_max", "state", "depth_in", "setpoint_in", "pwm_out", "prom", "ms_result", "init",
                 "step", "step_batch", "ms_compensate", "ms_compensate_first_order", "ms_crc4", "ms_depth_um",
                 "reset", "tunable_set_bits", "tunable_get_bits"]
        addr, size = self.elf.symbols["pil_api"]
        if size != 4 * len(names):
            raise PilError(f"pil_api is {size} bytes, expected {4 * len(names)}: emulator.py and pil_main.c differ")
        vals = dict(zip(names, self.words(addr, len(names))))
        if vals["magic"] != 0x50494C31:
            raise PilError("pil_api magic wrong")
        for k in names[8:]:
            vals[k] &= ~1                                 # Thumb bit off: call() adds it
        return vals

    # -- stack -----------------------------------------------------------------------------
    def paint_stack(self) -> None:
        """Fill the whole stack region with the pattern (the high-water mark starts at 0)."""
        self.write(self.stack_start, struct.pack("<I", STACK_PATTERN) * (self.stack_size // 4))

    @property
    def stack_bytes(self) -> int:
        """Deepest stack use since the last paint: _estack minus the lowest word that changed."""
        import numpy as np

        w = np.frombuffer(self.read(self.stack_start, self.stack_size), dtype="<u4")
        changed = np.flatnonzero(w != STACK_PATTERN)
        return 0 if changed.size == 0 else self.stack_size - 4 * int(changed[0])

    # -- instruction counting ------------------------------------------------------------------
    def _set_mode(self, mode: str) -> None:
        """Install the hooks of one counting mode: native, python, or code (python blocks + UC_HOOK_CODE)."""
        if mode == self.mode:
            return
        import ctypes

        from unicorn.unicorn_py3.unicorn import uclib

        for kind, h in self._hooks:
            if kind == "native":
                uclib.uc_hook_del(self.uc._uch, h)
            else:
                self.uc.hook_del(h)
        self._hooks = []
        if mode == "native":
            mod = _native_hook_lib()
            if mod is None:
                raise PilError("no host C compiler for the native block hook; use counter='python'")

            self._image_buf = ctypes.create_string_buffer(self.flash_image, len(self.flash_image))
            try:
                from .cycles import cycle_tables

                cyc, brk = cycle_tables(self.elf.path, FLASH[0], len(self.flash_image))
                self._cyc_buf = ctypes.create_string_buffer(cyc, len(cyc))
                self._brk_buf = ctypes.create_string_buffer(brk, len(brk))
                cyc_p, brk_p = (ctypes.addressof(b) for b in (self._cyc_buf, self._brk_buf))
            except (OSError, subprocess.CalledProcessError):
                cyc_p = brk_p = None                      # no objdump: instructions only
            ffi = mod.ffi

            def ptr(ctype, addr):
                return ffi.cast(ctype, addr or 0)

            c = ffi.new("pil_counter_t *", {
                "limit": DEFAULT_LIMIT, "image": ptr("const uint8_t *", ctypes.addressof(self._image_buf)),
                "base": FLASH[0], "len": len(self.flash_image), "ret_addr": RETURN,
                "emu_stop": ptr("int (*)(void *)", ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value),
                "cyc": ptr("const uint8_t *", cyc_p), "brk": ptr("const uint8_t *", brk_p)})
            self._native = (mod, c)
            hh = ctypes.c_size_t()
            fn = ctypes.c_void_p(int(ffi.cast("uintptr_t", ffi.addressof(mod.lib, "pil_block_hook"))))
            err = uclib.uc_hook_add(self.uc._uch, ctypes.byref(hh), self.uc_mod.UC_HOOK_BLOCK, fn,
                                    ctypes.c_void_p(int(ffi.cast("uintptr_t", c))), 1, 0)
            if err != 0:
                raise PilError(f"uc_hook_add of the native block hook failed ({err})")
            self._hooks.append(("native", hh.value))
        elif mode in ("python", "code"):
            self._hooks.append(("py", self.uc.hook_add(self.uc_mod.UC_HOOK_BLOCK, self._on_block)))
            if mode == "code":
                self._hooks.append(("py", self.uc.hook_add(self.uc_mod.UC_HOOK_CODE, self._on_code)))
        else:
            raise ValueError(f"counting mode {mode!r}")
        self.uc.ctl_flush_tb()        # hooks are compiled into the translated blocks
        self.mode = mode

    def _on_block(self, uc, address, size, _user):
        k = (address << 16) | size
        n = self._blocks.get(k)
        if n is None:
            n = 0 if address == RETURN else thumb_insn_count(bytes(uc.mem_read(address, size)))
            self._blocks[k] = n
        if self._trace is not None and address != RETURN:
            self._trace.append((address, size))
        self._count += n
        if self._count > self._limit:
            uc.emu_stop()

    def _on_code(self, uc, address, _size, _user):
        if address != RETURN:
            self._code_seen.append(address)

    _trace = None

    def call(self, func: int | str, *args: int, count: str | None = None, limit: int = DEFAULT_LIMIT) -> int:
        """Call a Thumb function (address or symbol) with 32-bit arguments under the AAPCS; returns r0.

        count: None (the machine's counter), "native", "python", or "code": Python block counting
        plus UC_HOOK_CODE, which sets last_code_count (instructions UC_HOOK_CODE reported) and
        last_it_skipped (instructions of the blocks entered that it did not report; every one is
        checked to be in an IT block, else PilError)."""
        A = self.A
        addr = (self.sym(func) if isinstance(func, str) else func) & ~1
        self._set_mode(count or self.counter)
        sp = self.estack
        extra = [a & 0xFFFFFFFF for a in args[4:]]
        if extra:
            sp -= 8 * ((4 * len(extra) + 7) // 8)        # AAPCS: sp 8-byte aligned at the call
            self.write(sp, struct.pack(f"<{len(extra)}I", *extra))
        regs = (A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3)
        for reg, val in zip(regs, args[:4]):
            self.uc.reg_write(reg, val & 0xFFFFFFFF)
        self.uc.reg_write(A.UC_ARM_REG_SP, sp)
        self.uc.reg_write(A.UC_ARM_REG_LR, RETURN | 1)
        native = self.mode == "native"
        if native:
            c = self._native[1]
            c.count, c.limit, c.outside = 0, limit, 0
            c.cycles, c.taken, c.prev_end, c.prev_branch = 0, 0, 0, 0
        else:
            self._count, self._limit = 0, limit
        if self.mode == "code":
            self._trace, self._code_seen = [], []
        try:
            self.uc.emu_start(addr | 1, RETURN)
        except self.uc_mod.UcError as e:
            pc = self.uc.reg_read(A.UC_ARM_REG_PC)
            raise PilError(f"call of 0x{addr:08x} faulted at pc 0x{pc:08x}: {e}") from None
        count_now = self._native[1].count if native else self._count
        pc = self.uc.reg_read(A.UC_ARM_REG_PC)
        if pc != RETURN:
            raise PilError(f"call of 0x{addr:08x} did not return (pc 0x{pc:08x} after {count_now} instructions)")
        if native and self._native[1].outside:
            raise PilError(f"call of 0x{addr:08x} ran code outside flash: instructions not counted")
        self.calls += 1
        self.last_instructions = count_now
        if native and self._native[1].cyc:
            from .cycles import FLASH_WAIT_STATES, TAKEN_PENALTY

            c = self._native[1]
            self.last_cycles = c.cycles + TAKEN_PENALTY * c.taken
            self.last_cycles_flash = self.last_cycles + FLASH_WAIT_STATES * c.taken
        else:
            self.last_cycles = self.last_cycles_flash = None
        if self.mode == "code":
            self.last_trace = list(self._trace)        # the blocks entered (the return itself is not run)
            self._check_code_trace()
        return self.uc.reg_read(A.UC_ARM_REG_R0)

    def _it_shadows(self) -> set:
        """Addresses IT instructions make conditional, decoding each function from its start."""
        if getattr(self, "_shadow", None) is None:
            self._shadow = set()
            for start, size, _name in self.elf.funcs:
                off = start - FLASH[0]
                if 0 <= off and off + size <= len(self.flash_image):
                    self._shadow |= it_shadow(self.flash_image[off:off + size], start)
        return self._shadow

    def _check_code_trace(self) -> None:
        """Match UC_HOOK_CODE's addresses against the blocks: what it left out must be IT-conditional."""
        seen, shadow = self._code_seen, self._it_shadows()
        j, skipped = 0, 0
        for address, size in self._trace:
            code = self.read(address, size)
            i = 0
            while i < size - 1:
                a = address + i
                if j < len(seen) and seen[j] == a:
                    j += 1
                elif a in shadow:
                    skipped += 1
                else:
                    raise PilError(f"UC_HOOK_CODE did not report 0x{a:08x}, which no IT makes conditional")
                i += 4 if (code[i + 1] >> 3) >= 0b11101 else 2
        if j != len(seen):
            raise PilError(f"UC_HOOK_CODE reported {len(seen) - j} instructions outside the blocks counted")
        self.last_code_count, self.last_it_skipped = len(seen), skipped
        self._trace = None

    def profile(self, func: int | str, *args: int) -> dict:
        """Instructions of one call by function symbol (Python block hook), largest first."""
        self._set_mode("python")
        self._trace = []
        try:
            self.call(func, *args, count="python")
            trace = self._trace
        finally:
            self._trace = None
        import bisect

        funcs = self.elf.funcs
        starts = [f[0] for f in funcs]

        out: dict = {}
        for address, size in trace:
            k = bisect.bisect_right(starts, address) - 1
            name = funcs[k][2] if k >= 0 and address < starts[k] + funcs[k][1] else f"0x{address:08x}"
            out[name] = out.get(name, 0) + self._blocks[(address << 16) | size]
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))
