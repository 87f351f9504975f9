"""The PIL image: generate the controller, cross-compile it with the firmware's flags, link, check.

The image (firmware_stm32/pil/pil_main.c + pil.ld) holds the generated controller and the
MS5837 compensation functions, compiled with the firmware's arm-none-eabi-gcc flags and
linked without board code.  It lives in build/pil/<key>/ (ABCDEPTH_BUILD overrides `build`),
where the key is the hash of every source, the flags and the compiler's version, so a stale
ELF is never used.  The build refuses an image whose controller uses the FPU or that links a
soft-float helper (__aeabi_f*/__aeabi_d* and friends).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from codegen.generate import render, sources_hash, write
from codegen.profile import Profile
from codegen.contract import firmware_flags
from codegen.resources import firmware_dir
from codegen.variants import variant_for

from .elf import ElfInfo, object_sizes, read_elf
from .errors import PilError

FW_DIR = firmware_dir()          # the installed firmware sources (a wheel carries them)
ROOT = FW_DIR.parent
PIL_DIR = FW_DIR / "pil"
APP_DIR = FW_DIR / "app"
PIL_SOURCES = [PIL_DIR / "pil_main.c", PIL_DIR / "pil.ld", APP_DIR / "ms5837.c", APP_DIR / "ms5837.h",
               APP_DIR / "abc_bus.h"]

CROSS = os.environ.get("CROSS", "arm-none-eabi-")
CC = CROSS + "gcc"
INSTALL_HINT = "apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi"

# The firmware's flags, read from firmware_stm32/Makefile (their one home: codegen/contract.py
# firmware_flags); the controller also gets the Makefile's -Wshadow -Wconversion.
ARCH = firmware_flags()["arch"]
CFLAGS = firmware_flags()["cflags"]
CTL_CFLAGS = ["-Wshadow", "-Wconversion"]
LDFLAGS = ARCH + ["--specs=nano.specs", "-nostartfiles", "-Wl,--gc-sections", "-Wl,--fatal-warnings"]

# Soft-float helpers (as tests/firmware/test_board_build.py recognises them).
SOFT_FLOAT = re.compile(
    r"^(__aeabi_(d|f)\w*|__aeabi_[ui]?l?2[df]|__aeabi_[ui]2[df]"
    r"|__(add|sub|mul|div|neg)[sd]f3|__(extend|trunc)\w*[sd]f2|__fix\w*[sd]fsi|__float\w*si[sd]f"
    r"|__(eq|ne|lt|le|gt|ge|unord)[sd]f2)$")
# Any VFP instruction in a disassembly (Thumb-2 integer mnemonics never start with 'v').
FPU_INSN = re.compile(r"^\s*[0-9a-f]+:\s+(?:[0-9a-f]{4}\s?){1,2}\s+(v[a-z0-9.]+)\b", re.M)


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



@dataclass
class PilImage:
    elf: Path
    key: str
    design: object          # the variant's design (codegen/law: FixedLaw or F32Law)
    info: dict = field(default_factory=dict)   # build.json: flags, compiler, sizes, helpers


def _run(cmd: list, cwd: Path) -> None:
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0 or p.stderr.strip():
        # -Werror makes warnings errors; any other output on stderr is reported too
        raise PilError(f"PIL build failed: {' '.join(cmd)}\n{p.stdout}{p.stderr}")


#: the integer controller's functions whose float argument or result moves between s0 and a core
#: register (vmov) under the hard-float ABI: abc_tunable_set/abc_tunable_get (no float arithmetic)
FLOAT_API = ("abc_tunable_set", "abc_tunable_get")
FLOAT_MOVES = ("vmov", "vstr", "vldr")


def _functions(dis: str) -> list[tuple[str, str]]:
    """(name, disassembly) of each function in an objdump -d listing."""
    parts = re.split(r"^[0-9a-f]+ <([^>]+)>:\s*$", dis, flags=re.M)
    return list(zip(parts[1::2], parts[2::2]))


def _check_image(elf: ElfInfo, ctl_obj: Path, float_controller: bool = False) -> dict:
    """No soft-float helpers; an integer controller uses no FPU instruction, a float32 one no
    double-precision instruction (the M4F's FPU is single precision)."""
    soft = sorted(n for n in elf.symbols if SOFT_FLOAT.match(n))
    if soft:
        raise PilError(f"PIL image links soft-float helpers: {', '.join(soft)}")
    dis = subprocess.run([CROSS + "objdump", "-d", str(ctl_obj)], capture_output=True, text=True, check=True).stdout
    fpu = sorted(set(FPU_INSN.findall(dis)))
    api_moves = sorted({i for fn, body in _functions(dis) if fn in FLOAT_API for i in FPU_INSN.findall(body)})
    if not float_controller:
        # what the tunable-gain API moves (checked below) is not the controller's arithmetic
        fpu = sorted({i for fn, body in _functions(dis) if fn not in FLOAT_API for i in FPU_INSN.findall(body)})
    if not float_controller:
        # an integer controller: no FPU instruction, except the moves of the float argument and result
        # of the tunable-gain API between s0 and a core register or the stack (hard-float ABI), in
        # those functions only: no floating-point arithmetic anywhere
        bad = sorted({f"{fn}: {i}" for fn, body in _functions(dis) for i in FPU_INSN.findall(body)
                      if not (fn in FLOAT_API and i in FLOAT_MOVES)})
        if bad:
            raise PilError(f"the generated controller uses FPU instructions: {', '.join(bad)}")
    double = sorted(i for i in fpu if i.endswith(".f64"))
    if double:
        raise PilError(f"the float32 controller uses double-precision instructions: {', '.join(double)}")
    dis_all = subprocess.run([CROSS + "objdump", "-d", str(elf.path)], capture_output=True, text=True, check=True).stdout
    helpers = sorted(n for n in elf.symbols if n.startswith("__") and not n.startswith(("__stack", "__exidx"))
                     and elf.symbols[n][1] > 0)
    return {"soft_float_helpers": soft, "fpu_insns_controller": fpu, "fpu_moves_tunable_api": api_moves,
            "fpu_insns_image": sorted(set(FPU_INSN.findall(dis_all))), "libgcc_helpers": helpers}


def build_image(profile: Profile, fd=None, opt: str = "-Os") -> PilImage:
    """Generate, cross-compile and link the PIL image for `profile` (cached by key).

    opt replaces the firmware's -Os (for comparisons only: the firmware is built -Os)."""
    miss = toolchain_missing()
    if miss:
        raise PilError(miss)
    if not re.fullmatch(r"-O[0-3sgz]|-Ofast", opt):
        raise ValueError(f"opt {opt!r}")
    cflags = [opt if f == "-Os" else f for f in CFLAGS]
    v = variant_for(profile)
    d = fd or v.design(profile)
    files = dict(render(profile, d))
    # the state struct's offsets, in the variant's field order, for the host's layout check
    files["pil_state_layout.h"] = ("/* Generated by host/pil/build.py: offsetof each abc_state_t field, in order. */\n"
                                   "#define PIL_STATE_OFFSETS " +
                                   ", ".join(f"OFF_S({f.name})" for f in v.state_fields(profile, d)) + "\n")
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
                               str(tmp / "pil.elf")] + [str(obj / n) for n in objs] + ["-lm"], tmp)   # -lm as the firmware links
        elf = read_elf(tmp / "pil.elf")
        info = _check_image(elf, obj / "abc_controller.o", float_controller=v.sig_ctype == "float")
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
