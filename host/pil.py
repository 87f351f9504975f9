"""Processor-in-the-loop (PIL): the generated controller and the MS5837 math on an emulated Cortex-M4.

The PIL image (firmware_stm32/pil/pil_main.c + pil.ld) holds the generated controller and
the MS5837 compensation functions, compiled with the firmware's arm-none-eabi-gcc flags and
linked without board code.  It lives in build/pil/<key>/ (ABCDEPTH_BUILD overrides `build`),
where the key is the hash of every source, the flags and the compiler's version, so a stale
ELF is never used.  The build refuses an image whose controller uses the FPU or that links a
soft-float helper (__aeabi_f*/__aeabi_d* and friends).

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

API:
    toolchain_missing() -> str | None           why PIL cannot run here (names the package), or None
    build_image(profile, fd=None, opt="-Os") -> PilImage   the keyed build (elf, key, design, info:
                                                 flags, object sizes, helpers linked)
    PilMachine(elf, counter=None)                the emulator: call(func, *args, count=) -> r0,
                                                 last_instructions, read/write/words, paint_stack(),
                                                 stack_bytes, profile(func, *args) -> {function: n}
    ArmController(profile, fd=None, image=None)  init() / step(st, z_um, zd_um) / to_fstate(st) / batch()
                                                 like host.cbuild.CController; + d, last_instructions,
                                                 step_instructions, stack_bytes, reset_counts()
    ArmMS5837(machine=None, profile=None)        compensate(v, prom, d1, d2) -> dict, compensate_first_order,
                                                 crc4(prom) -> int, depth_um(p_pa, surface_pa, rho) -> int
    ms5837_arm(kind, *args)                      the same through a shared image
    verify_arm(profile, steps, seed=1, runs=None) -> dict   three-column lockstep (twin, host C, ARM C)
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from codegen.fixed_design import FixedDesign, design
from codegen.fixed_reference import STATE_FIELDS, FixedABC, FState
from codegen.generate import render, sources_hash, state_fields, write
from codegen.profile import Profile

ROOT = Path(__file__).resolve().parents[1]
FW_DIR = ROOT / "firmware_stm32"
PIL_DIR = FW_DIR / "pil"
APP_DIR = FW_DIR / "app"
PIL_SOURCES = [PIL_DIR / "pil_main.c", PIL_DIR / "pil.ld", APP_DIR / "ms5837.c", APP_DIR / "ms5837.h",
               APP_DIR / "abc_bus.h"]

CROSS = os.environ.get("CROSS", "arm-none-eabi-")
CC = CROSS + "gcc"
INSTALL_HINT = "apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi"

# The firmware's flags (firmware_stm32/Makefile: ARCH, CFLAGS without the dependency files;
# the controller also gets the Makefile's -Wshadow -Wconversion).
ARCH = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]
CFLAGS = ARCH + ["-Os", "-std=c99", "-ffunction-sections", "-fdata-sections", "-Wall", "-Wextra", "-Werror",
                 "-ffp-contract=off", "-g"]
CTL_CFLAGS = ["-Wshadow", "-Wconversion"]
LDFLAGS = ARCH + ["--specs=nano.specs", "-nostartfiles", "-Wl,--gc-sections", "-Wl,--fatal-warnings"]

# Soft-float helpers (as tests/firmware/test_board_build.py recognises them).
SOFT_FLOAT = re.compile(
    r"^(__aeabi_(d|f)\w*|__aeabi_[ui]?l?2[df]|__aeabi_[ui]2[df]"
    r"|__(add|sub|mul|div|neg)[sd]f3|__(extend|trunc)\w*[sd]f2|__fix\w*[sd]fsi|__float\w*si[sd]f"
    r"|__(eq|ne|lt|le|gt|ge|unord)[sd]f2)$")
# Any VFP instruction in a disassembly (Thumb-2 integer mnemonics never start with 'v').
FPU_INSN = re.compile(r"^\s*[0-9a-f]+:\s+(?:[0-9a-f]{4}\s?){1,2}\s+(v[a-z0-9.]+)\b", re.M)

FLASH = (0x08000000, 1024 * 1024)
SRAM = (0x20000000, 192 * 1024)
SCS = (0xE000E000, 0x1000)
RET_PAGE = (0x1FFF0000, 0x1000)
RETURN = RET_PAGE[0] + 0x100           # lr = RETURN | 1; the page holds `b .`
STACK_PATTERN = 0xC5A5E5F5
DEFAULT_LIMIT = 5_000_000              # instructions per call before a call is stopped as runaway


class PilError(RuntimeError):
    """The PIL image cannot be built or a call on it did not return normally."""


def toolchain_missing() -> str | None:
    """None when PIL can run here, else one line naming what to install."""
    if shutil.which(CC) is None:
        return f"{CC} not installed (Debian: {INSTALL_HINT})"
    for mod, pkg in (("unicorn", "unicorn"), ("elftools", "pyelftools")):
        try:
            __import__(mod)
        except ImportError:
            return f"Python package {pkg} not installed (pip install {pkg})"
    return None


def build_root() -> Path:
    return (Path(os.environ.get("ABCDEPTH_BUILD", "build")) / "pil").resolve()


def compiler_version() -> str:
    try:
        out = subprocess.run([CC, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as e:
        raise PilError(f"{CC} not usable ({e}); install it (Debian: {INSTALL_HINT})") from None
    return out.splitlines()[0].strip()


# ------------------------------------------------------------------------------------------
# ELF reading (pyelftools)
# ------------------------------------------------------------------------------------------
@dataclass
class ElfInfo:
    path: Path
    entry: int
    symbols: dict                 # name -> (value, size) of every named symbol
    segments: list                # (paddr, vaddr, filesz, memsz, data) of each PT_LOAD
    sections: dict                # name -> (addr, size, type, flags)
    funcs: list = field(default_factory=list)   # (start, size, name) of every function, by address


def read_elf(path: Path) -> ElfInfo:
    from elftools.elf.elffile import ELFFile

    with open(path, "rb") as f:
        ef = ELFFile(f)
        if ef["e_machine"] != "EM_ARM":
            raise PilError(f"{path.name}: not an ARM ELF")
        syms, funcs = {}, set()
        symtab = ef.get_section_by_name(".symtab")
        for s in symtab.iter_symbols():
            if s.name and not s.name.startswith("$") and s["st_info"]["type"] in ("STT_FUNC", "STT_OBJECT",
                                                                                 "STT_NOTYPE"):
                syms.setdefault(s.name, (s["st_value"], s["st_size"]))
            if s["st_info"]["type"] == "STT_FUNC" and s.name:
                funcs.add((s["st_value"] & ~1, s["st_size"], s.name))
        segs = [(seg["p_paddr"], seg["p_vaddr"], seg["p_filesz"], seg["p_memsz"], seg.data())
                for seg in ef.iter_segments() if seg["p_type"] == "PT_LOAD"]
        secs = {s.name: (s["sh_addr"], s["sh_size"], s["sh_type"], s["sh_flags"]) for s in ef.iter_sections()}
        # assembler functions without a size (libgcc's __aeabi_uldivmod): up to the next function
        fl = sorted(funcs)
        fl = [(a, s or ((fl[i + 1][0] - a) if i + 1 < len(fl) else 2), n) for i, (a, s, n) in enumerate(fl)]
        return ElfInfo(Path(path), ef["e_entry"], syms, segs, secs, fl)


def object_sizes(obj: Path) -> dict:
    """Flash and RAM of one relocatable object, from its allocated sections."""
    from elftools.elf.constants import SH_FLAGS
    from elftools.elf.elffile import ELFFile

    out = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    with open(obj, "rb") as f:
        for s in ELFFile(f).iter_sections():
            fl = s["sh_flags"]
            if not fl & SH_FLAGS.SHF_ALLOC or s["sh_size"] == 0:
                continue
            if s["sh_type"] == "SHT_NOBITS":
                out["bss"] += s["sh_size"]
            elif fl & SH_FLAGS.SHF_EXECINSTR:
                out["text"] += s["sh_size"]
            elif fl & SH_FLAGS.SHF_WRITE:
                out["data"] += s["sh_size"]
            elif s.name.startswith((".rodata", ".ARM")) or s["sh_type"] == "SHT_PROGBITS":
                out["rodata"] += s["sh_size"]
    out["flash"] = out["text"] + out["rodata"] + out["data"]
    out["ram"] = out["data"] + out["bss"]
    return out


# ------------------------------------------------------------------------------------------
# Build
# ------------------------------------------------------------------------------------------
@dataclass
class PilImage:
    elf: Path
    key: str
    design: FixedDesign
    info: dict = field(default_factory=dict)   # build.json: flags, compiler, sizes, helpers


def _run(cmd: list, cwd: Path) -> None:
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0 or p.stderr.strip():
        # -Werror makes warnings errors; any other output on stderr is reported too
        raise PilError(f"PIL build failed: {' '.join(cmd)}\n{p.stdout}{p.stderr}")


def _check_image(elf: ElfInfo, ctl_obj: Path) -> dict:
    soft = sorted(n for n in elf.symbols if SOFT_FLOAT.match(n))
    if soft:
        raise PilError(f"PIL image links soft-float helpers: {', '.join(soft)}")
    dis = subprocess.run([CROSS + "objdump", "-d", str(ctl_obj)], capture_output=True, text=True, check=True).stdout
    fpu = sorted(set(FPU_INSN.findall(dis)))
    if fpu:
        raise PilError(f"the generated controller uses FPU instructions: {', '.join(fpu)}")
    dis_all = subprocess.run([CROSS + "objdump", "-d", str(elf.path)], capture_output=True, text=True, check=True).stdout
    helpers = sorted(n for n in elf.symbols if n.startswith("__") and not n.startswith(("__stack", "__exidx"))
                     and elf.symbols[n][1] > 0)
    return {"soft_float_helpers": soft, "fpu_insns_controller": fpu,
            "fpu_insns_image": sorted(set(FPU_INSN.findall(dis_all))), "libgcc_helpers": helpers}


def build_image(profile: Profile, fd: FixedDesign | None = None, opt: str = "-Os") -> PilImage:
    """Generate, cross-compile and link the PIL image for `profile` (cached by key).

    opt replaces the firmware's -Os (for comparisons only: the firmware is built -Os)."""
    miss = toolchain_missing()
    if miss:
        raise PilError(miss)
    if not re.fullmatch(r"-O[0-3sgz]|-Ofast", opt):
        raise ValueError(f"opt {opt!r}")
    cflags = [opt if f == "-Os" else f for f in CFLAGS]
    d = fd or design(profile)
    files = render(profile, d)
    h = hashlib.sha256()
    h.update(sources_hash(files).encode())
    for src in PIL_SOURCES:
        h.update(src.name.encode() + b"\0" + src.read_bytes() + b"\0")
    h.update(" ".join(cflags + ["|"] + CTL_CFLAGS + ["|"] + LDFLAGS).encode())
    h.update(compiler_version().encode())
    key = h.hexdigest()[:16]
    root = build_root()
    out = root / key
    elf_path = out / "pil.elf"
    meta = out / "build.json"
    if elf_path.exists() and meta.exists():
        return PilImage(elf_path, key, d, json.loads(meta.read_text()))

    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}."))
    try:
        gen = tmp / "generated"
        write(files, gen)
        obj = tmp / "obj"
        obj.mkdir()
        objs = {"abc_controller.o": (gen / "abc_controller.c", CTL_CFLAGS + [f"-I{gen}"]),
                "ms5837.o": (APP_DIR / "ms5837.c", [f"-I{APP_DIR}"]),
                "pil_main.o": (PIL_DIR / "pil_main.c", [f"-I{gen}", f"-I{APP_DIR}"])}
        for name, (src, extra) in objs.items():
            _run([CC] + cflags + extra + ["-c", str(src), "-o", str(obj / name)], tmp)
        _run([CC] + LDFLAGS + ["-T", str(PIL_DIR / "pil.ld"), f"-Wl,-Map={tmp / 'pil.map'}", "-o",
                               str(tmp / "pil.elf")] + [str(obj / n) for n in objs], tmp)
        elf = read_elf(tmp / "pil.elf")
        info = _check_image(elf, obj / "abc_controller.o")
        info.update(key=key, profile=profile.name, profile_sha256=profile.sha256, compiler=compiler_version(),
                    cflags=cflags, controller_cflags=CTL_CFLAGS, ldflags=LDFLAGS + ["-T", "pil.ld"],
                    objects={n: object_sizes(obj / n) for n in objs})
        (tmp / "build.json").write_text(json.dumps(info, indent=1))
        try:
            os.rename(tmp, out)          # atomic: another process may have won the race
        except OSError:
            if not elf_path.exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return PilImage(elf_path, key, d, json.loads(meta.read_text()))


# ------------------------------------------------------------------------------------------
# The emulator
# ------------------------------------------------------------------------------------------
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


# A translation-block hook in C: the same decoding as thumb_insn_count, on a copy of the flash
# image, without a Python call per block (about 10x faster than the Python hook).
HOOK_C = r"""
#include <stdint.h>
typedef struct {
    uint64_t count;      /* instructions in the blocks entered since reset */
    uint64_t limit;      /* stop the emulation when count exceeds it */
    uint64_t outside;    /* blocks outside the image copy (not counted: the call is refused) */
    const uint8_t *image;
    uint64_t base;
    uint64_t len;
    uint64_t ret_addr;   /* the return address: its block is not counted */
    int (*emu_stop)(void *uc);
} pil_counter_t;

void pil_block_hook(void *uc, uint64_t address, uint32_t size, void *user)
{
    pil_counter_t *c = (pil_counter_t *)user;
    uint64_t off = address - c->base, i = 0, n = 0;
    if (address == c->ret_addr) {
        return;
    }
    if (address < c->base || off + size > c->len) {
        c->outside++;
        return;
    }
    while (i + 1 < size) {
        i += (c->image[off + i + 1] >> 3) >= 0x1Du ? 4u : 2u;
        n++;
    }
    c->count += n;
    if (c->count > c->limit) {
        c->emu_stop(uc);
    }
}
"""


def _native_hook_lib():
    """The C block hook as a ctypes library (built once with the host compiler), or None."""
    import ctypes

    cc = os.environ.get("CC", "gcc")
    if shutil.which(cc) is None:
        return None
    key = hashlib.sha256((HOOK_C + cc).encode()).hexdigest()[:16]
    out = build_root() / f"hook_{key}"
    so = out / "pil_hook.so"
    if not so.exists():
        build_root().mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=build_root(), prefix=f".hook_{key}."))
        try:
            (tmp / "pil_hook.c").write_text(HOOK_C)
            p = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-std=c99", "-Wall", "-Wextra", "-Werror",
                                "-o", str(tmp / "pil_hook.so"), str(tmp / "pil_hook.c")], capture_output=True, text=True)
            if p.returncode != 0:
                return None
            try:
                os.rename(tmp, out)
            except OSError:
                if not so.exists():
                    return None
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    try:
        return ctypes.CDLL(str(so))
    except OSError:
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
                 "reset"]
        addr, size = self.elf.symbols["pil_api"]
        if size != 4 * len(names):
            raise PilError(f"pil_api is {size} bytes, expected {4 * len(names)}: host/pil.py and pil_main.c differ")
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
            lib = _native_hook_lib()
            if lib is None:
                raise PilError("no host C compiler for the native block hook; use counter='python'")

            class Counter(ctypes.Structure):
                _fields_ = [("count", ctypes.c_uint64), ("limit", ctypes.c_uint64), ("outside", ctypes.c_uint64),
                            ("image", ctypes.c_void_p), ("base", ctypes.c_uint64), ("len", ctypes.c_uint64),
                            ("ret_addr", ctypes.c_uint64), ("emu_stop", ctypes.c_void_p)]

            self._image_buf = ctypes.create_string_buffer(self.flash_image, len(self.flash_image))
            c = Counter(0, DEFAULT_LIMIT, 0, ctypes.cast(self._image_buf, ctypes.c_void_p), FLASH[0],
                        len(self.flash_image), RETURN, ctypes.cast(uclib.uc_emu_stop, ctypes.c_void_p).value)
            self._native = (lib, c)
            hh = ctypes.c_size_t()
            fn = ctypes.cast(lib.pil_block_hook, ctypes.c_void_p)
            err = uclib.uc_hook_add(self.uc._uch, ctypes.byref(hh), self.uc_mod.UC_HOOK_BLOCK, fn,
                                    ctypes.c_void_p(ctypes.addressof(c)), 1, 0)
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
        if self.mode == "code":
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


# ------------------------------------------------------------------------------------------
# The controller on ARM
# ------------------------------------------------------------------------------------------
class ArmState:
    """Handle of a controller state: the raw bytes of abc_state_t (mutated in place by step)."""

    __slots__ = ("raw",)

    def __init__(self, raw: bytes):
        self.raw = raw


def _s32(x: int) -> int:
    return x - (1 << 32) if x & 0x80000000 else x


class ArmController:
    """The generated C controller on the emulated Cortex-M4, behind host.cbuild.CController's interface.

    init() -> state, step(state, z_um, zd_um) -> state (the same object, updated),
    to_fstate(state) -> FState, batch(state, z_um, zd_um) -> PWM list.  Also: d (the design),
    last_instructions, step_instructions (one count per step since reset_counts()),
    stack_bytes (high-water since the last paint), image (the PilImage), m (the PilMachine)."""

    name = "ABC_arm"

    def __init__(self, profile: Profile, fd: FixedDesign | None = None, image: PilImage | None = None):
        self.image = image or build_image(profile, fd)
        self.d = self.image.design
        self.m = PilMachine(self.image.elf)
        self.api = self.m.api
        self._fields = state_fields(self.d)
        self._check_layout()
        self.step_instructions: list[int] = []
        self.last_instructions = 0

    def _check_layout(self) -> None:
        fmt, off, plan = "<", 0, []
        for f in self._fields:
            if f.ctype not in ("int32_t", "uint32_t"):
                raise PilError(f"state field {f.name}: type {f.ctype} not handled")
            n = f.length or 1
            fmt += ("i" if f.ctype == "int32_t" else "I") * n
            plan.append((f.name, off // 4, f.length))
            off += 4 * n
        self.state_size = off
        addr, size = self.m.elf.symbols["pil_state"]
        lay = self.m.words(self.m.sym("pil_layout"), len(STATE_FIELDS) + 1)
        if size != off or lay[0] != off:
            raise PilError(f"abc_state_t: host layout {off} bytes, ELF pil_state {size}, sizeof {lay[0]}")
        for (name, w, _n), o in zip(plan, lay[1:]):
            if 4 * w != o:
                raise PilError(f"abc_state_t.{name}: host offset {4 * w}, ARM offsetof {o}")
        self._struct = struct.Struct(fmt)
        self._plan = plan
        self.state_addr = addr

    def _load(self, st: ArmState) -> None:
        # always written: the target holds one pil_state, the host any number of handles
        self.m.write(self.state_addr, st.raw)

    def _store(self, st: ArmState) -> None:
        st.raw = self.m.read(self.state_addr, self.state_size)

    def init(self) -> ArmState:
        self.m.call(self.api["init"], self.state_addr)
        st = ArmState(b"")
        self._store(st)
        return st

    def step(self, st: ArmState, z_um: int, zd_um: int) -> ArmState:
        if not (-2**31 <= z_um < 2**31 and -2**31 <= zd_um < 2**31):
            raise OverflowError(f"inputs ({z_um}, {zd_um}) outside int32_t")
        self._load(st)
        self.m.call(self.api["step"], self.state_addr, z_um, zd_um)
        self._store(st)
        self.last_instructions = self.m.last_instructions
        self.step_instructions.append(self.last_instructions)
        return st

    def to_fstate(self, st: ArmState) -> FState:
        w = self._struct.unpack(st.raw)
        vals = {name: (tuple(w[i:i + n]) if n else w[i]) for name, i, n in self._plan}
        return FState(**vals)

    def batch(self, st: ArmState, z_um, zd_um) -> list:
        """abc_step_batch on the target, in chunks of the image's buffer size."""
        z_um, zd_um = list(z_um), list(zd_um)
        out, bmax = [], self.api["batch_max"]
        self._load(st)
        for i in range(0, len(z_um), bmax):
            zc, dc = z_um[i:i + bmax], zd_um[i:i + bmax]
            n = len(zc)
            self.m.write(self.api["depth_in"], struct.pack(f"<{n}i", *zc))
            self.m.write(self.api["setpoint_in"], struct.pack(f"<{n}i", *dc))
            self.m.call(self.api["step_batch"], self.state_addr, self.api["depth_in"], self.api["setpoint_in"],
                        self.api["pwm_out"], n)
            out += struct.unpack(f"<{n}i", self.m.read(self.api["pwm_out"], 4 * n))
        self._store(st)
        return out

    @property
    def stack_bytes(self) -> int:
        return self.m.stack_bytes

    def reset_counts(self) -> None:
        """Forget the per-step counts and repaint the stack."""
        self.step_instructions = []
        self.m.paint_stack()


# ------------------------------------------------------------------------------------------
# MS5837 driver math on ARM
# ------------------------------------------------------------------------------------------
MS5837_RESULT_FIELDS = (("temp_centi_c", "i"), ("pressure_pa", "i"), ("p_raw", "i"), ("dt", "i"), ("temp1", "i"),
                        ("off1", "q"), ("sens1", "q"), ("p1_raw", "i"), ("ti", "i"), ("offi", "q"), ("sensi", "q"),
                        ("d1", "I"), ("d2", "I"))


class ArmMS5837:
    """ms5837_compensate / _first_order / crc4 / depth_um of firmware_stm32/app/ms5837.c on the Cortex-M4."""

    def __init__(self, machine: PilMachine | None = None, profile: Profile | None = None):
        if machine is None:
            from codegen.profile import load_profile

            machine = PilMachine(build_image(profile or load_profile()).elf)
        self.m = machine
        self.api = machine.api
        n_state = len(STATE_FIELDS) + 1
        lay = machine.words(machine.sym("pil_layout") + 4 * n_state, 1 + len(MS5837_RESULT_FIELDS))
        self.result_size, self._offsets = lay[0], lay[1:]
        size = machine.elf.symbols["pil_ms_result"][1]
        if size != self.result_size:
            raise PilError(f"ms5837_result_t: sizeof {self.result_size}, pil_ms_result {size}")
        for (name, code), off in zip(MS5837_RESULT_FIELDS, self._offsets):
            if off % struct.calcsize(code):
                raise PilError(f"ms5837_result_t.{name} at {off}: misaligned for {code}")
        self.last_instructions = 0

    def _prom(self, prom) -> None:
        prom = list(prom) + [0] * (8 - len(prom))
        self.m.write(self.api["prom"], struct.pack("<8H", *[p & 0xFFFF for p in prom[:8]]))

    def _result(self) -> dict:
        raw = self.m.read(self.api["ms_result"], self.result_size)
        return {name: struct.unpack_from("<" + code, raw, off)[0]
                for (name, code), off in zip(MS5837_RESULT_FIELDS, self._offsets)}

    def compensate(self, variant: int, prom, d1: int, d2: int, first_order: bool = False) -> dict:
        """The ms5837_result_t fields as a dict (second order unless first_order)."""
        self._prom(prom)
        self.m.write(self.api["ms_result"], b"\xa5" * self.result_size)   # every field must be written
        fn = self.api["ms_compensate_first_order" if first_order else "ms_compensate"]
        self.m.call(fn, variant, self.api["prom"], d1, d2, self.api["ms_result"])
        self.last_instructions = self.m.last_instructions
        return self._result()

    def compensate_first_order(self, variant: int, prom, d1: int, d2: int) -> dict:
        return self.compensate(variant, prom, d1, d2, first_order=True)

    def crc4(self, prom) -> int:
        self._prom(prom)
        r = self.m.call(self.api["ms_crc4"], self.api["prom"]) & 0xFF
        self.last_instructions = self.m.last_instructions
        return r

    def depth_um(self, pressure_pa: int, surface_pa: int, rho_kg_m3: int) -> int:
        r = _s32(self.m.call(self.api["ms_depth_um"], pressure_pa, surface_pa, rho_kg_m3 & 0xFFFF))
        self.last_instructions = self.m.last_instructions
        return r


_MS_SHARED: ArmMS5837 | None = None


def ms5837_arm(kind: str, *args):
    """Run one MS5837 function on the ARM build (a shared image of the default profile).

    kind: "compensate" (variant, prom, d1, d2) -> dict, "first_order" (same) -> dict,
    "crc4" (prom) -> int, "depth_um" (pressure_pa, surface_pa, rho) -> int."""
    global _MS_SHARED
    if _MS_SHARED is None:
        _MS_SHARED = ArmMS5837()
    fn = {"compensate": _MS_SHARED.compensate, "first_order": _MS_SHARED.compensate_first_order,
          "crc4": _MS_SHARED.crc4, "depth_um": _MS_SHARED.depth_um}[kind]
    return fn(*args)


# ------------------------------------------------------------------------------------------
# Three-column lockstep
# ------------------------------------------------------------------------------------------
def verify_arm(profile: Profile, steps: int, seed: int = 1, runs: int | None = None, progress: bool = False) -> dict:
    """Lockstep of the Python fixed twin, the host C and the ARM C over the inputs of host.verify.verify.

    Every field of the state is compared after every step; on the first differing bit the
    result has a "mismatch" entry (run, step, signal, the three values, the recent inputs)."""
    import random

    from .cbuild import CController
    from .verify import _diff, adversarial_inputs, closed_loop_inputs

    c = CController(profile)
    arm = ArmController(profile, fd=c.d)
    twin = FixedABC(profile, fd=c.d)
    rng = random.Random(seed)
    runs = runs or max(2, min(40, steps // 2000))
    per = max(1, steps // runs)
    n_adv = max(1, runs // 4)
    arm.reset_counts()
    total = 0
    mismatch = None
    max_diff = 0
    for ri in range(runs):
        n = per if ri < runs - 1 else steps - per * (runs - 1)
        adversarial = ri >= runs - n_adv
        name = f"{'adversarial' if adversarial else 'closed-loop'}#{ri}"
        sc, sa, sp = c.init(), arm.init(), twin.init()
        gen = adversarial_inputs(profile, rng, n) if adversarial else closed_loop_inputs(profile, rng, n)
        history: list = []
        k = 0
        try:
            zin = next(gen)
            while True:
                history.append(zin)
                history = history[-5:]
                sp = twin.step(sp, *zin)
                sc = c.step(sc, *zin)
                sa = arm.step(sa, *zin)
                a, b = c.to_fstate(sc), arm.to_fstate(sa)
                if not (a == sp == b):
                    da, db, dp = a.as_dict(), b.as_dict(), sp.as_dict()
                    for key in dp:
                        if not (dp[key] == da[key] == db[key]):
                            vals = {"python_fixed": dp[key], "c_host": da[key], "c_arm": db[key]}
                            max_diff = max(_diff(dp[key], da[key]), _diff(dp[key], db[key]), _diff(da[key], db[key]))
                            mismatch = {"run": name, "step": k, "signal": key, "values": vals,
                                        "inputs": [list(x) for x in history]}
                            break
                    break
                k += 1
                zin = gen.send(a.pwm) if not adversarial else next(gen)
        except StopIteration:
            pass
        if mismatch:
            total += k + 1
            runs_done = ri + 1
            break
        total += k
        runs_done = ri + 1
        if progress:
            sys.stderr.write(f"\rverify --target arm: run {ri + 1}/{runs}, {total} steps")
            sys.stderr.flush()
    if progress:
        sys.stderr.write("\n")
    counts = arm.step_instructions or [0]
    out = {"target": "arm", "steps": total, "runs": runs_done, "max_lsb_diff": max_diff,
           "instructions_per_step": {"min": min(counts), "median": int(statistics.median_low(counts)),
                                     "max": max(counts)},
           "stack_bytes": arm.stack_bytes}
    if mismatch:
        out["mismatch"] = mismatch
    return out
