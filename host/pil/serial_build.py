"""The board's PIL image (`make pil-image`, `abcdepth pil --build`): the board layer, the generated
controller and firmware_stm32/pil/pil_serial.c, cross-compiled with the firmware's flags and linked
with the firmware's linker script; it runs on the STM32F429 (or the virtual board) and answers
`abcdepth pil --port` over USART1.

The controller object is compiled exactly as in the flight image (`make firmware`: the firmware's
CFLAGS plus -Wshadow -Wconversion, from the same generated abc_controller.c), so the cycles measured
are those of the flight code. The board layer is compiled without the application's settings
(ABC_APP_SETTINGS): the image knows no ESC band and holds neutral; its UART runs at `baud` (default
115200, docs/pil.md "Why a separate image"). Output: build/pil-serial/<key>/pil-serial.elf (.bin,
.map, build.json), where the key hashes the generated files, every source, the flags and the compiler.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from codegen.generate import render, sources_hash, write
from codegen.profile import Profile
from codegen.variants import variant_for

from .build import CC, CFLAGS, CROSS, CTL_CFLAGS, FW_DIR, LDFLAGS, _run, compiler_version, toolchain_missing
from .errors import PilError

DEFAULT_BAUD = 115200
#: the RX ring of the board's UART in this image: a whole request (<= 140 bytes) and the next one's start
RX_BUF = 512


def board_sources() -> list[str]:
    """BOARD_SRCS of firmware_stm32/Makefile (its one home)."""
    text = (FW_DIR / "Makefile").read_text()
    m = re.search(r"^BOARD_SRCS\s*:=\s*(.*)$", text, re.M)
    if m is None:
        raise PilError("firmware_stm32/Makefile: BOARD_SRCS not found")
    return m.group(1).split()


def build_root() -> Path:
    return (Path(os.environ.get("ABCDEPTH_BUILD", "build")) / "pil-serial").resolve()


@dataclass
class SerialImage:
    elf: Path
    key: str
    sources_hash: str        # the generated files' hash the image reports (INFO) and the PC checks
    profile_sha: str
    baud: int
    design: object = field(repr=False)


def generated_hash(profile: Profile, design=None) -> tuple[str, object]:
    """(first 16 hex digits of the generated sources' hash, design): what the image and the PC compare."""
    v = variant_for(profile)
    d = design or v.design(profile)
    return sources_hash(dict(render(profile, d)))[:16], d


def build_serial_image(profile: Profile, baud: int = DEFAULT_BAUD, design=None) -> SerialImage:
    miss = toolchain_missing()
    if miss:
        raise PilError(miss)
    if not 1200 <= baud <= 4_000_000:
        raise PilError(f"--baud {baud}: give a rate between 1200 and 4000000 (115200 works with every adapter)")
    v = variant_for(profile)
    d = design or v.design(profile)
    files = dict(render(profile, d))
    shash = sources_hash(files)[:16]
    from codegen.telemetry import generate_mavlink

    root = build_root()
    mav = generate_mavlink(root / "mavlink")
    bsrc = board_sources()
    srcs = [FW_DIR / "board" / s for s in bsrc] + [FW_DIR / "pil" / "pil_serial.c"]
    hdrs = sorted((FW_DIR / "board").glob("*.h")) + sorted((FW_DIR / "hal").glob("*.h")) + [FW_DIR / "app" / "abc_bus.h"]
    ld = [FW_DIR / "ld" / "stm32f429_memory.ld", FW_DIR / "ld" / "sections.ld"]
    defs = [f"-DBOARD_UART_BAUD={baud}u", f"-DBOARD_UART_RX_BUF_SIZE={RX_BUF}u"]
    h = hashlib.sha256()
    h.update(sources_hash(files).encode())
    for p in srcs + hdrs + ld:
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    h.update(" ".join(CFLAGS + defs + ["|"] + CTL_CFLAGS + ["|"] + LDFLAGS).encode())
    h.update(compiler_version().encode())
    h.update((mav / ".pymavlink-version").read_bytes())
    key = h.hexdigest()[:16]
    out = root / key
    elf = out / "pil-serial.elf"
    meta = out / "build.json"
    if not (elf.exists() and meta.exists()):
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=root, prefix=f".{key}."))
        try:
            gen = tmp / "generated"
            write(files, gen)
            obj = tmp / "obj"
            obj.mkdir()
            inc = [f"-I{FW_DIR / 'board'}", f"-I{FW_DIR / 'hal'}", f"-I{FW_DIR / 'app'}"]
            objs = []
            for s in bsrc:
                o = obj / (Path(s).stem + ".o")
                _run([CC] + inc + CFLAGS + defs + ["-c", str(FW_DIR / "board" / s), "-o", str(o)], tmp)
                objs.append(o)
            o = obj / "abc_controller.o"
            _run([CC] + CFLAGS + CTL_CFLAGS + [f"-I{gen}", "-c", str(gen / "abc_controller.c"), "-o", str(o)], tmp)
            objs.append(o)
            o = obj / "pil_serial.o"
            _run([CC] + inc + [f"-I{gen}", "-isystem", str(mav)] + CFLAGS + defs +
                 [f'-DPIL_SOURCES_HASH="{shash}"', "-c", str(FW_DIR / "pil" / "pil_serial.c"), "-o", str(o)], tmp)
            objs.append(o)
            _run([CC] + LDFLAGS + [f"-L{FW_DIR / 'ld'}", "-T", str(ld[0]), f"-Wl,-Map={tmp / 'pil-serial.map'}",
                                   "-o", str(tmp / "pil-serial.elf")] + [str(x) for x in objs] + ["-lm"], tmp)
            _run([CROSS + "objcopy", "-O", "binary", str(tmp / "pil-serial.elf"), str(tmp / "pil-serial.bin")], tmp)
            shutil.rmtree(gen)   # the sources are regenerated from the profile; the key names them
            (tmp / "build.json").write_text(json.dumps({
                "key": key, "profile": profile.name, "profile_sha256": profile.sha256, "sources_hash": shash,
                "baud": baud, "compiler": compiler_version(), "cflags": CFLAGS + defs,
                "controller_cflags": CTL_CFLAGS}, indent=1))
            try:
                os.rename(tmp, out)
            except OSError:
                if not elf.exists():
                    raise
        finally:
            if tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
    return SerialImage(elf, key, shash, profile.sha256[:16], baud, d)
