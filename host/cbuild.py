"""Host build of the generated C controller: gcc through cffi, keyed by the sources' hash.

The extension's module name carries the hash of the generated sources and the compile
flags, so a stale build is never loaded: a changed profile or template gives another
module.  Builds live in build/cffi/ under the working directory (ABCDEPTH_BUILD overrides).

build_c is the same for any C (the test fixtures of the drivers and the board's arithmetic, the
emulators' block hooks): one cached cffi extension, its declarations cut from the header itself
(cdef_of), so no hand copy of a struct or a prototype can drift from the C.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
from pathlib import Path

from codegen.generate import render, sources_hash, write
from codegen.variants import variant_for
from codegen.profile import Profile

BASE_FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wshadow", "-Wconversion", "-Werror", "-fno-wrapv"]
SANITIZE = {
    "none": ([], []),
    # CPython builds with -fwrapv, which hides signed overflow from UBSan: -fno-wrapv above
    "undefined": (["-fsanitize=undefined", "-fno-sanitize-recover=all"], ["-fsanitize=undefined"]),
    # ASan in an uninstrumented Python needs LD_PRELOAD of libasan (see sanitizer_env)
    "address": (["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer"],
                ["-fsanitize=address,undefined"]),
}


def build_root() -> Path:
    return (Path(os.environ.get("ABCDEPTH_BUILD", "build")) / "cffi").resolve()


def cdef_text(fields_) -> str:
    lines = ["typedef struct abc_state {"]
    for f in fields_:
        lines.append(f"    {f.ctype} {f.name}{f.dims};")
    lines += ["} abc_state_t;",
              "typedef struct { char name[17]; float lo, hi; float dflt; } abc_tunable_t;",
              "extern const abc_tunable_t abc_tunables[];",
              "int abc_tunable_set(abc_state_t *st, uint32_t idx, float value);",
              "float abc_tunable_get(const abc_state_t *st, uint32_t idx);",
              "void abc_init(abc_state_t *st);",
              "void abc_step(abc_state_t *st, int32_t depth_um, int32_t setpoint_um);",
              "void abc_step_batch(abc_state_t *st, const int32_t *depth_um, const int32_t *setpoint_um,"
              " int32_t *pwm_us, uint32_t n);",
              "void abc_step_states(abc_state_t *st, const int32_t *depth_um, const int32_t *setpoint_um,"
              " int32_t *pwm_us, uint32_t n);"]
    return "\n".join(lines)


def build(profile: Profile, sanitize: str = "none", quiet: bool = True):
    """Generate, compile and import the controller for `profile`; return (module, design, key).

    The design and the extra compile flags are the variant object's (codegen/variants.py): a
    FixedDesign, or an F32Design built with -ffp-contract=off so it matches its twin bit for bit.
    """
    import cffi

    v = variant_for(profile)
    d = v.design(profile)
    fields_, extra = v.state_fields(profile, d), list(v.cflags)
    files = render(profile, d)
    cflags, ldflags = SANITIZE[sanitize]
    cflags = cflags + extra
    key = hashlib.sha256((sources_hash(files) + " ".join(BASE_FLAGS + cflags)).encode()).hexdigest()[:16]

    def setup(src_dir: Path):
        write(files, src_dir)
        ffi = cffi.FFI()
        ffi.cdef(cdef_text(fields_))
        ffi.set_source(f"_abc_{key}", '#include "abc_controller.h"', sources=[str(src_dir / "abc_controller.c")],
                       include_dirs=[str(src_dir)], extra_compile_args=BASE_FLAGS + cflags, extra_link_args=ldflags)
        return ffi

    return compile_cached(f"_abc_{key}", setup, quiet), d, key


def _extension(out: Path, modname: str) -> Path | None:
    """The built extension for this interpreter's ABI (a shared build/ may hold other Pythons')."""
    import importlib.machinery

    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = out / f"{modname}{suffix}"
        if p.exists():
            return p
    return None


def compile_cached(modname: str, setup, quiet: bool = True):
    """Import the cffi extension `modname`, building it first if build_root() has none.

    `setup(src_dir)` writes the sources into src_dir and returns the configured cffi.FFI. The
    build happens in a temporary directory renamed into place, so concurrent builds of one key
    (sweep workers, parallel tests) never see half a build; the name carries the hash of every
    source and flag, so a stale build is never loaded.
    """
    import contextlib
    import io
    import shutil
    import tempfile

    if modname in sys.modules:
        return sys.modules[modname]
    out = build_root() / modname
    so = _extension(out, modname)
    if so is None:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=modname + ".", dir=out.parent))
        try:
            ffi = setup(tmp / "src")
            with contextlib.redirect_stdout(io.StringIO()) if quiet else contextlib.nullcontext():
                ffi.compile(tmpdir=str(tmp), verbose=not quiet)
            try:
                os.rename(tmp, out)
            except OSError:       # another process built the same key first: use its build
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        so = _extension(out, modname)
        if so is None:
            raise OSError(f"cffi build of {modname}: no extension for this Python in {out}")
    spec = importlib.util.spec_from_file_location(modname, so)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sys.modules[modname] = mod
    return mod


_DEFINE = re.compile(r"#define\s+([A-Za-z_]\w*)(\(?)\s*(.*)$")
_MARKER = re.compile(r'#\s+\d+\s+"((?:[^"\\]|\\.)*)"')
_FLOAT = re.compile(r"(?<![\w.])(\d+\.\d*|\.\d+|\d+[eE][-+]?\d+)")


def _strip_attributes(text: str) -> str:
    """`text` without GCC's __attribute__((...)) (pycparser, under cffi, does not read them)."""
    out, i = [], 0
    while True:
        j = text.find("__attribute__", i)
        if j < 0:
            return "".join(out) + text[i:]
        out.append(text[i:j])
        k = text.index("(", j)
        depth = 0
        while True:
            depth += {"(": 1, ")": -1}.get(text[k], 0)
            k += 1
            if depth == 0:
                break
        i = k


def _declarations(code: str) -> str:
    """Preprocessed C code with every function definition turned into its prototype, the storage
    words cffi does not take (static, inline) dropped and a repeated declaration kept once (a
    prototype, then its definition); types and prototypes stay, one per line."""
    code = _strip_attributes(code)
    code = re.sub(r'"(?:\\.|[^"\\\n])*"', '""', code)       # a brace or ';' in a literal counts for nothing
    code = re.sub(r"'(?:\\.|[^'\\\n])*'", "' '", code)
    out, depth, start, i = [], 0, 0, 0
    while i < len(code):
        c = code[i]
        if c == "{" and depth == 0 and code[start:i].rstrip().endswith(")"):
            out.append(code[start:i].rstrip() + ";")  # a definition: keep its head
            d, i = 1, i + 1
            while d:
                d += {"{": 1, "}": -1}.get(code[i], 0)
                i += 1
            start = i
            continue
        depth += {"{": 1, "}": -1}.get(c, 0)
        if c == ";" and depth == 0:
            out.append(code[start:i + 1])
            start = i + 1
        i += 1
    out.append(code[start:])
    seen: dict[str, None] = {}
    for decl in out:
        decl = " ".join(re.sub(r"\b(static|inline|__inline__|__inline)\b", " ", decl).split())
        if decl:
            seen.setdefault(decl)
    return "".join(d + "\n" for d in seen)


def cdef_of(headers, flags=(), include_dirs=()) -> str:
    """The cffi declarations of C headers, cut from the headers themselves: the preprocessor
    (the host gcc, -E -dD, with the -D/-U/-I/-std flags of the build) resolves the #if's, and
    what the named files declare is kept (not what they include from elsewhere): types, enums,
    prototypes (a static inline function's body cut off), and each object-like macro with an
    integer value as `#define NAME ...` (cffi reads the value from the compiled extension)."""
    import subprocess
    import tempfile

    headers = [Path(h).resolve() for h in headers]
    keep = {str(h) for h in headers}
    pp = [f for f in flags if f.startswith(("-D", "-U", "-I", "-std="))]
    with tempfile.TemporaryDirectory() as tmp:
        tu = Path(tmp) / "cdef.c"
        tu.write_text("".join(f'#include "{h}"\n' for h in headers))
        p = subprocess.run([os.environ.get("CC", "gcc"), "-E", "-dD", *pp, *(f"-I{d}" for d in include_dirs),
                            str(tu)], capture_output=True, text=True)
    if p.returncode != 0:
        raise OSError(f"preprocessing {', '.join(h.name for h in headers)} failed: {p.stderr.strip()[:500]}")
    macros: dict[str, str] = {}
    code, here = [], False
    for ln in p.stdout.splitlines():
        m = _MARKER.match(ln)
        if m:
            here = os.path.realpath(m.group(1)) in keep
            continue
        if not here:
            continue
        m = _DEFINE.match(ln)
        if m:
            name, fn, value = m.groups()
            value = value.strip()
            if not fn and value and '"' not in value and "'" not in value and "*)" not in value \
                    and not _FLOAT.search(value):
                macros[name] = value
            continue
        if ln.startswith("#undef"):
            macros.pop(ln.split()[1], None)
            continue
        if not ln.startswith("#"):
            code.append(ln)
    return "".join(f"#define {n} ...\n" for n in macros) + _declarations("\n".join(code))


def build_c(name: str, header, sources=(), flags=(), *, include_dirs=(), link_flags=(), preamble: str = "",
            cdef_extra: str = "", quiet: bool = True):
    """Compile C into a cffi extension and import it (compile_cached: built once per content).

    `header`: a header path, a list of them, or C text (then written as `<name>.h`): the extension
    includes it, and its cffi declarations are cut from it (cdef_of). `sources`: .c files compiled
    in; `flags`: the compile flags (link_flags for the link); `preamble`: C added after the
    includes, `cdef_extra`: declarations added to the cut (callbacks, sanitizer hooks). The module
    name carries the hash of every input, every file in include_dirs and the flags."""
    import cffi

    headers = [header] if isinstance(header, (str, Path)) else list(header)
    texts = [h for h in headers if isinstance(h, str) and not isinstance(h, Path)]
    paths = [Path(h).resolve() for h in headers if isinstance(h, Path)]
    if texts and paths or len(texts) > 1:
        raise ValueError("build_c: give header paths, or one header as C text")
    sources = [Path(s).resolve() for s in sources]
    dirs = list(dict.fromkeys([str(h.parent) for h in paths] + [str(Path(d).resolve()) for d in include_dirs]))
    h = hashlib.sha256()
    for part in ([*texts, preamble, cdef_extra, " ".join(flags), " ".join(link_flags), *dirs]
                 + [p.read_text() for p in paths + sources]
                 + [f.read_text() for d in dirs for f in sorted(Path(d).iterdir()) if f.suffix in (".h", ".c")]):
        h.update(part.encode() + b"\0")
    modname = f"_{name}_{h.hexdigest()[:16]}"

    def setup(src_dir: Path):
        src_dir.mkdir(parents=True, exist_ok=True)
        hdrs = paths
        if texts:
            hdrs = [src_dir / f"{name}.h"]
            hdrs[0].write_text(texts[0])
        inc = [str(src_dir)] + dirs
        ffi = cffi.FFI()
        ffi.cdef(cdef_of(hdrs, flags, inc) + cdef_extra)
        ffi.set_source(modname, "".join(f'#include "{p.name}"\n' for p in hdrs) + preamble,
                       sources=[str(s) for s in sources], include_dirs=inc,
                       extra_compile_args=list(flags), extra_link_args=list(link_flags))
        return ffi

    return compile_cached(modname, setup, quiet)


def sanitizer_env() -> dict:
    """Environment for a child process that loads an ASan-built extension."""
    import subprocess

    lib = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True, text=True).stdout.strip()
    env = dict(os.environ)
    env["LD_PRELOAD"] = lib
    env["ASAN_OPTIONS"] = "detect_leaks=0:abort_on_error=1"
    return env


class CController:
    """The generated C controller behind the twin's interface: init() -> state, step(state, z_um, zd_um)."""

    name = "ABC_c"

    def __init__(self, profile: Profile, sanitize: str = "none"):
        self.lib_mod, self.d, self.key = build(profile, sanitize)
        self.ffi, self.lib = self.lib_mod.ffi, self.lib_mod.lib
        self.variant = variant_for(profile)
        self.variant_profile = profile
        self._fields = self.variant.state_fields(profile, self.d)
        self._state_type = type(self.variant.twin(profile, self.d).init())

    def init(self):
        st = self.ffi.new("abc_state_t *")
        self.lib.abc_init(st)
        return st

    def step(self, st, z_um: int, zd_um: int):
        self.lib.abc_step(st, z_um, zd_um)
        return st

    @property
    def tunables(self) -> tuple:
        """The profile's [tunable] gains (codegen.profile.Tunable), in abc_tunables[] order."""
        return self.variant_profile.tunable

    def tunable_set(self, st, idx: int, value: float):
        """abc_tunable_set: (accepted, st) — st changed in place when accepted, as the twin's returns it."""
        if not 0 <= idx < 2**32:
            return False, st
        return self.lib.abc_tunable_set(st, idx, value) == 0, st

    def tunable_get(self, st, idx: int) -> float:
        """abc_tunable_get: the value in force (a float32, as a Python float)."""
        return float(self.lib.abc_tunable_get(st, idx))

    def to_fstate(self, st):
        """The C state as the twin's state type (FState, or F32State for the f32 variant)."""
        vals = {}
        for f in self._fields:
            x = getattr(st, f.name)
            vals[f.name] = tuple(x[i] for i in range(f.length)) if f.length else x
        return self._state_type.from_values(vals)

    def batch(self, st, z_um, zd_um):
        n = len(z_um)
        zb = self.ffi.new("int32_t[]", list(z_um))
        db = self.ffi.new("int32_t[]", list(zd_um))
        pb = self.ffi.new("int32_t[]", n)
        self.lib.abc_step_batch(st, zb, db, pb, n)
        return list(pb)
