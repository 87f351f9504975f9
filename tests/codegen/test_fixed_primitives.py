"""C (codegen/c/abc_fixed.h) vs Python (codegen/fixedpoint.py) fixed-point primitives.

The header is compiled with cffi into an extension (host.cbuild.build_c, cached by content;
UBSan enabled, aborting on the first undefined behaviour) and every primitive is compared
with the Python reference on extreme operands, seeded random operands and
hypothesis-generated operands: results and saturation counts must be equal.
Independent mathematical properties (Fraction-based rounding, math.isqrt,
interpolation error bounds, Q-format selection) are checked as well.
"""

from __future__ import annotations

import math
import re
import shutil
import subprocess
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codegen import fixedpoint as fx

HEADER = Path(fx.__file__).resolve().parent / "c" / "abc_fixed.h"

I32_MIN, I32_MAX = fx.INT32_MIN, fx.INT32_MAX
I64_MIN, I64_MAX = fx.INT64_MIN, fx.INT64_MAX
U32_MAX, U64_MAX = fx.UINT32_MAX, fx.UINT64_MAX

N_RANDOM = 3000
HYP = settings(
    max_examples=5 * settings.default.max_examples // 2,     # 250 by default
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)

# ---------------------------------------------------------------------------
# building the C side
# ---------------------------------------------------------------------------

SOURCE = """
#include "abc_fixed.h"
int64_t  w_shr_floor(int64_t x, int n) { return abcq_shr_floor(x, n); }
int64_t  w_shr_round(int64_t x, int n) { return abcq_shr_round(x, n); }
int32_t  w_sat32(int64_t x, uint32_t *sat) { return abcq_sat32(x, sat); }
int32_t  w_sat_range(int64_t x, int32_t lo, int32_t hi, uint32_t *sat)
{ return abcq_sat_range(x, lo, hi, sat); }
int32_t  w_add_sat(int32_t a, int32_t b, uint32_t *sat) { return abcq_add_sat(a, b, sat); }
int32_t  w_sub_sat(int32_t a, int32_t b, uint32_t *sat) { return abcq_sub_sat(a, b, sat); }
int32_t  w_mul_q(int32_t a, int32_t b, int n, uint32_t *sat) { return abcq_mul_q(a, b, n, sat); }
int32_t  w_div_q(int64_t num, int32_t den, int n, uint32_t *sat)
{ return abcq_div_q(num, den, n, sat); }
uint32_t w_isqrt64(uint64_t x) { return abcq_isqrt64(x); }
int32_t  w_interp_u(const int32_t *table, int n_points, int32_t x, int k)
{ return abcq_interp_u(table, n_points, x, k); }
int32_t  w_interp_u16(const uint16_t *table, int n_points, int32_t x, int k, int s)
{ return abcq_interp_u16(table, n_points, x, k, s); }
int32_t  w_shr_round32(int32_t x, int n) { return abcq_shr_round32(x, n); }
int32_t  w_mul_q_fit(int32_t a, int32_t b, int n) { return abcq_mul_q_fit(a, b, n); }
int      w_fast(void) { return ABCQ_FAST; }
int32_t  w_gain(uint32_t bits, int power, uint32_t cq, int fc, int frac) { return abcq_gain(bits, power, cq, fc, frac); }
int      w_f32_in_box(uint32_t b, uint32_t lo, uint32_t hi) { return abcq_f32_in_box(b, lo, hi); }

/* UB in the header kills the interpreter (-fno-sanitize-recover).  Make it a
   SIGABRT so pytest's faulthandler prints the Python traceback of the
   offending test; the UBSan report goes to the captured stderr, so rerun that
   test with -s to read it.  (UBSAN_OPTIONS in the environment overrides.) */
const char *__ubsan_default_options(void);
const char *__ubsan_default_options(void) { return "abort_on_error=1:print_stacktrace=1"; }
"""

# CPython's own build flags (reused by cffi) contain -fwrapv, which makes signed
# overflow defined and so invisible to UBSan; -fno-wrapv (placed after them)
# restores standard C semantics so an int64 overflow in the header aborts.
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wconversion", "-Werror",
          "-fsanitize=undefined", "-fno-sanitize-recover", "-fno-wrapv"]


@pytest.fixture(scope="module", params=["fast", "portable"])
def clib(request):
    """The compiled primitives, in both of the header's forms (abc_fixed.h ABCQ_FAST: the GCC
    form with arithmetic shifts, overflow builtins and 32-bit divisions, and the portable C99
    form, -DABCQ_PORTABLE): an object with ``.ffi`` and ``.lib``.  Every test below runs on both."""
    from host.cbuild import build_c

    form = request.param
    # the wrappers (SOURCE) are the header: their prototypes are the cffi declarations
    mod = build_c(f"abcq_fixed_test_{form}", SOURCE, [], CFLAGS + (["-DABCQ_PORTABLE"] if form == "portable" else []),
                  include_dirs=[HEADER.parent], link_flags=["-fsanitize=undefined"])
    assert mod.lib.w_fast() == (1 if form == "fast" else 0), "the header did not pick the form asked for"
    return mod


class Pair:
    """Paired C / Python saturation counters."""

    def __init__(self, ffi, start: int = 0):
        self.c = ffi.new("uint32_t *", start)
        self.py = fx.SatCounter(start)

    def check(self, ctx=""):
        assert self.c[0] == self.py.count, f"sat count mismatch {ctx}"


# ---------------------------------------------------------------------------
# operand generators
# ---------------------------------------------------------------------------


def spread_ints(rng, bits: int, size: int, signed: bool = True) -> list[int]:
    """Random ints with uniformly distributed bit length (hits every magnitude)."""
    lengths = rng.integers(0, bits + 1, size=size)
    out = []
    for L in lengths:
        L = int(L)
        if L == 0:
            v = 0
        elif L == 1:
            v = 1
        else:  # exactly L bits: top bit set, the rest random
            v = (1 << (L - 1)) | int(rng.integers(0, 1 << (L - 1), dtype=np.uint64))
        if signed and rng.integers(0, 2):
            v = -v
        out.append(v)
    return out


def clip(v: int, lo: int, hi: int) -> int:
    return max(lo, min(hi, v))


def edge64() -> list[int]:
    vals = {0, 1, -1, I64_MIN, I64_MAX, I64_MIN + 1, I64_MAX - 1,
            I32_MIN, I32_MAX, I32_MIN - 1, I32_MAX + 1}
    for p in range(0, 63):
        for d in (-1, 0, 1):
            vals.add(clip((1 << p) + d, I64_MIN, I64_MAX))
            vals.add(clip(-(1 << p) + d, I64_MIN, I64_MAX))
    return sorted(vals)


def edge32() -> list[int]:
    vals = {0, 1, -1, I32_MIN, I32_MAX, I32_MIN + 1, I32_MAX - 1}
    for p in range(0, 31):
        for d in (-1, 0, 1):
            vals.add(clip((1 << p) + d, I32_MIN, I32_MAX))
            vals.add(clip(-(1 << p) + d, I32_MIN, I32_MAX))
    return sorted(vals)


E64 = edge64()
E32 = edge32()
E32_SMALL = [0, 1, -1, 2, -2, I32_MIN, I32_MAX, I32_MIN + 1, I32_MAX - 1,
             1 << 15, -(1 << 15), (1 << 16) - 1, 1 << 30, -(1 << 30)]
SHIFTS = [0, 1, 2, 15, 16, 30, 31, 32, 61, 62]

i64s = st.integers(I64_MIN, I64_MAX)
i32s = st.integers(I32_MIN, I32_MAX)
shifts = st.integers(0, 62)


def rng_for(name: str):
    """A seeded Generator per test (stable across runs and Python versions)."""
    return np.random.default_rng([20240611, *name.encode()])


# ---------------------------------------------------------------------------
# header hygiene
# ---------------------------------------------------------------------------


def _strip_comments(src: str) -> str:
    src = re.sub(r"/\*.*?\*/", " ", src, flags=re.S)
    return re.sub(r"//[^\n]*", " ", src)


def test_header_strict_compile(tmp_path):
    """Header compiles warning-free with the strict flag set, at -O0 and -O2, and in its portable form."""
    cc = shutil.which("gcc") or shutil.which("cc")
    assert cc, "no C compiler found"
    src = tmp_path / "use.c"
    src.write_text('#include "abc_fixed.h"\nint abcq_dummy(void);\n'
                   "int abcq_dummy(void) { uint32_t s = 0u; return abcq_mul_q(1, 2, 1, &s); }\n")
    for opt in ("-O0", "-O2", "-DABCQ_PORTABLE"):
        subprocess.run(
            [cc, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Wshadow", "-Wconversion",
             "-Wsign-conversion", "-Werror", opt, "-I", str(HEADER.parent), "-c", str(src),
             "-o", str(tmp_path / "use.o")],
            check=True, capture_output=True, text=True,
        )


def test_header_has_no_float_and_divides_only_in_div_q_gain_and_the_32_bit_helpers():
    """Divisions only in abcq_div_q, abcq_gain (the run-time 1/epsilon) and the fast form's
    32-bit helpers (abcq_udiv32, abcq_isqrt32, abcq_divlu: no 64-bit type in them, so UDIV, not
    libgcc)."""
    code = _strip_comments(HEADER.read_text())
    assert not re.search(r"\b(float|double)\b", code)
    assert re.findall(r"#include\s*<([^>]+)>", code) == ["stdint.h"]
    assert "#include \"" not in code
    # bodies of abcq_div_q and abcq_gain (the run-time 1/epsilon): from the definition to the next
    # top-level function
    outside = code
    for fn in ("abcq_div_q", "abcq_gain", "abcq_udiv32", "abcq_isqrt32", "abcq_divlu"):
        m = re.search(fn + r"\s*\([^)]*\)\s*\{(.*?)\n\}", outside, flags=re.S)
        assert m, f"{fn} not found"
        if fn in ("abcq_udiv32", "abcq_isqrt32", "abcq_divlu"):
            assert "64" not in m.group(0), f"{fn} must divide in 32 bits"
        outside = outside[: m.start()] + outside[m.end():]
    assert "/" not in outside
    assert "%" not in outside
    assert "keep them in step" in HEADER.read_text()


# ---------------------------------------------------------------------------
# shr_floor / shr_round
# ---------------------------------------------------------------------------


def _cmp_shr(clib, x, n):
    assert clib.lib.w_shr_floor(x, n) == fx.shr_floor(x, n) == x >> n, (x, n)
    exact = math.floor(Fraction(x, 1 << n) + Fraction(1, 2))
    assert clib.lib.w_shr_round(x, n) == fx.shr_round(x, n) == exact, (x, n)


def test_shr_edges(clib):
    for x in E64:
        for n in SHIFTS:
            _cmp_shr(clib, x, n)


def test_shr_random(clib):
    rng = rng_for("shr")
    xs = spread_ints(rng, 63, N_RANDOM)
    ns = rng.integers(0, 63, size=N_RANDOM)
    for x, n in zip(xs, ns):
        _cmp_shr(clib, clip(x, I64_MIN, I64_MAX), int(n))


@HYP
@given(x=i64s, n=shifts)
def test_shr_hypothesis(clib, x, n):
    _cmp_shr(clib, x, n)


def test_shr_round_is_textbook_form_where_defined():
    """shr_round == shr_floor(x + 2**(n-1), n) wherever that sum fits int64."""
    rng = rng_for("textbook")
    for x in E64 + [clip(v, I64_MIN, I64_MAX) for v in spread_ints(rng, 63, 500)]:
        for n in range(1, 63):
            if x + (1 << (n - 1)) <= I64_MAX:
                assert fx.shr_round(x, n) == fx.shr_floor(x + (1 << (n - 1)), n)


def test_shr_round_halves_go_up():
    assert fx.shr_round(1, 1) == 1
    assert fx.shr_round(-1, 1) == 0
    assert fx.shr_round(3, 1) == 2
    assert fx.shr_round(-3, 1) == -1
    assert fx.shr_round(I64_MAX, 62) == 2
    assert fx.shr_round(I64_MIN, 62) == -2
    assert fx.shr_floor(-1, 62) == -1


def test_python_domain_checks():
    with pytest.raises(ValueError):
        fx.shr_floor(0, 63)
    with pytest.raises(ValueError):
        fx.shr_round(I64_MAX + 1, 1)
    with pytest.raises(ValueError):
        fx.add_sat(I32_MAX + 1, 0)
    with pytest.raises(TypeError):
        fx.mul_q(1.0, 1, 0)
    with pytest.raises(TypeError):
        fx.sat32(5, [0])
    with pytest.raises(ValueError):
        fx.sat_range(0, 2, 1)
    with pytest.raises(ValueError):
        fx.div_q(1 << 40, 3, 23)
    assert fx.div_q(np.int64(7), np.int32(2), 0) == 4  # numpy integers accepted


# ---------------------------------------------------------------------------
# sat32 / sat_range / add_sat / sub_sat / mul_q
# ---------------------------------------------------------------------------


def _cmp_sat32(clib, p, x):
    assert clib.lib.w_sat32(x, p.c) == fx.sat32(x, p.py) == clip(x, I32_MIN, I32_MAX), x
    p.check(x)


def _cmp_sat_range(clib, p, x, lo, hi):
    assert clib.lib.w_sat_range(x, lo, hi, p.c) == fx.sat_range(x, lo, hi, p.py) == clip(x, lo, hi)
    p.check((x, lo, hi))


def _cmp_addsub(clib, p, a, b):
    assert clib.lib.w_add_sat(a, b, p.c) == fx.add_sat(a, b, p.py) == clip(a + b, I32_MIN, I32_MAX)
    p.check(("add", a, b))
    assert clib.lib.w_sub_sat(a, b, p.c) == fx.sub_sat(a, b, p.py) == clip(a - b, I32_MIN, I32_MAX)
    p.check(("sub", a, b))


def _cmp_mul(clib, p, a, b, n):
    before = p.py.count
    exact = math.floor(Fraction(a * b, 1 << n) + Fraction(1, 2))
    r = fx.mul_q(a, b, n, p.py)
    assert clib.lib.w_mul_q(a, b, n, p.c) == r == clip(exact, I32_MIN, I32_MAX), (a, b, n)
    p.check((a, b, n))
    assert p.py.count - before == (0 if I32_MIN <= exact <= I32_MAX else 1)


def test_sat_edges(clib):
    p = Pair(clib.ffi)
    for x in E64:
        _cmp_sat32(clib, p, x)
    bounds = [I32_MIN, -1000, -1, 0, 1, 1000, I32_MAX]
    for x in E64:
        for lo in bounds:
            for hi in bounds:
                if lo <= hi:
                    _cmp_sat_range(clib, p, x, lo, hi)
    assert p.py.count > 0


def test_sat_counter_is_sticky(clib):
    p = Pair(clib.ffi, U32_MAX - 1)
    for _ in range(3):
        _cmp_sat32(clib, p, I64_MAX)
        _cmp_addsub(clib, p, I32_MAX, I32_MAX)
    assert p.py.count == U32_MAX
    assert clib.lib.w_sat32(1 << 40, clib.ffi.NULL) == I32_MAX  # null = don't count
    assert fx.sat32(1 << 40, None) == I32_MAX


def test_addsub_mul_edges(clib):
    p = Pair(clib.ffi)
    for a in E32:
        for b in E32:
            _cmp_addsub(clib, p, a, b)
    for a in E32_SMALL:
        for b in E32_SMALL:
            for n in SHIFTS:
                _cmp_mul(clib, p, a, b, n)
    assert p.py.count > 0


def test_sat_family_random(clib):
    rng = rng_for("satfam")
    p = Pair(clib.ffi)
    x64 = [clip(v, I64_MIN, I64_MAX) for v in spread_ints(rng, 63, N_RANDOM)]
    a32 = [clip(v, I32_MIN, I32_MAX) for v in spread_ints(rng, 32, N_RANDOM)]
    b32 = [clip(v, I32_MIN, I32_MAX) for v in spread_ints(rng, 32, N_RANDOM)]
    ns = rng.integers(0, 63, size=N_RANDOM)
    for x, a, b, n in zip(x64, a32, b32, ns):
        _cmp_sat32(clib, p, x)
        lo, hi = min(a, b), max(a, b)
        _cmp_sat_range(clib, p, x, lo, hi)
        _cmp_addsub(clib, p, a, b)
        _cmp_mul(clib, p, a, b, int(n))
    assert p.py.count > N_RANDOM // 10


@HYP
@given(x=i64s, a=i32s, b=i32s, n=shifts)
def test_sat_family_hypothesis(clib, x, a, b, n):
    p = Pair(clib.ffi)
    _cmp_sat32(clib, p, x)
    _cmp_sat_range(clib, p, x, min(a, b), max(a, b))
    _cmp_addsub(clib, p, a, b)
    _cmp_mul(clib, p, a, b, n)


# ---------------------------------------------------------------------------
# div_q
# ---------------------------------------------------------------------------


def _div_exact(num, den, n):
    v = Fraction(num * (1 << n), den)
    m = math.floor(abs(v) + Fraction(1, 2))
    return -m if v < 0 else m


def _cmp_div(clib, p, num, den, n):
    before = p.py.count
    r = fx.div_q(num, den, n, p.py)
    assert clib.lib.w_div_q(num, den, n, p.c) == r, (num, den, n)
    p.check((num, den, n))
    if den <= 0:
        assert r == 0 and p.py.count - before == (1 if before < U32_MAX else 0)
    else:
        exact = _div_exact(num, den, n)
        assert r == clip(exact, I32_MIN, I32_MAX), (num, den, n)
        assert p.py.count - before == (0 if I32_MIN <= exact <= I32_MAX else 1)


def _in_div_domain(num, n):
    return abs(num) << n <= I64_MAX


def test_div_edges(clib):
    p = Pair(clib.ffi)
    dens = [I32_MIN, -1, 0, 1, 2, 3, 7, 1 << 15, (1 << 16) + 1, 1 << 30, I32_MAX - 1, I32_MAX]
    nums = E64
    for num in nums:
        for den in dens:
            for n in SHIFTS:
                if _in_div_domain(num, n):
                    _cmp_div(clib, p, num, den, n)
    # exact halves round away from zero
    assert fx.div_q(1, 2, 0) == 1 and fx.div_q(-1, 2, 0) == -1
    assert fx.div_q(3, 2, 0) == 2 and fx.div_q(-3, 2, 0) == -2
    assert fx.div_q(5, 4, 1) == 3 and fx.div_q(-5, 4, 1) == -3
    assert fx.div_q(I32_MAX, 1, 0) == I32_MAX
    assert fx.div_q(-(1 << 31), 1, 0) == I32_MIN
    s = fx.SatCounter()
    assert fx.div_q(1 << 31, 1, 0, s) == I32_MAX and s.count == 1
    assert fx.div_q(-(1 << 31) - 1, 1, 0, s) == I32_MIN and s.count == 2


def test_div_random(clib):
    rng = rng_for("div")
    p = Pair(clib.ffi)
    ns = [int(v) for v in rng.integers(0, 63, size=N_RANDOM)]
    dens = spread_ints(rng, 31, N_RANDOM, signed=False)
    for i, n in enumerate(ns):
        # numerator bit length up to 63 - n, so |num| * 2**n < 2**63
        L = int(rng.integers(0, 64 - n))
        num = 0 if L == 0 else int(rng.integers(0, 1 << L)) | (1 << (L - 1))
        if rng.integers(0, 2):
            num = -num
        den = clip(dens[i], 0, I32_MAX)
        if rng.integers(0, 50) == 0:
            den = -den
        _cmp_div(clib, p, num, den, n)
    # exact ties num * 2**n / den = q + 1/2 (rare at random): away from zero
    for _ in range(500):
        n = int(rng.integers(0, 8))
        den = 2 * int(rng.integers(1, 1 << 30))
        q = int(rng.integers(-(1 << 31), 1 << 31))
        tie = q * den + den // 2                     # = num * 2**n
        if tie % (1 << n) == 0 and _in_div_domain(tie >> n, n):
            _cmp_div(clib, p, tie >> n, den, n)
        _cmp_div(clib, p, q * den + den // 2, den, 0)


@st.composite
def div_args(draw):
    n = draw(shifts)
    lim = (1 << (63 - n)) - 1
    num = draw(st.integers(-lim, lim))
    den = draw(st.one_of(st.integers(1, I32_MAX), st.integers(1, 1000), st.integers(I32_MIN, 0)))
    return num, den, n


@HYP
@given(args=div_args())
def test_div_hypothesis(clib, args):
    _cmp_div(clib, Pair(clib.ffi), *args)


# ---------------------------------------------------------------------------
# isqrt64
# ---------------------------------------------------------------------------


def _cmp_isqrt(clib, x):
    assert clib.lib.w_isqrt64(x) == fx.isqrt64(x) == math.isqrt(x), x


def test_isqrt_edges(clib):
    vals = {0, 1, 2, 3, 4, U64_MAX, U64_MAX - 1, 1 << 63, (1 << 63) - 1, (1 << 62)}
    for r in [0, 1, 2, 3, 255, 256, 65535, 65536, (1 << 31) - 1, 1 << 31, U32_MAX - 1, U32_MAX]:
        for d in (-1, 0, 1):
            v = r * r + d
            if 0 <= v <= U64_MAX:
                vals.add(v)
    for p in range(64):
        vals.update(v for v in ((1 << p) - 1, 1 << p, (1 << p) + 1) if v <= U64_MAX)
    for x in sorted(vals):
        _cmp_isqrt(clib, x)


def test_isqrt_random(clib):
    rng = rng_for("isqrt")
    xs = [int(v) for v in rng.integers(0, U64_MAX, size=N_RANDOM, dtype=np.uint64, endpoint=True)]
    xs += spread_ints(rng, 64, N_RANDOM, signed=False)
    roots = [int(v) for v in rng.integers(0, U32_MAX, size=N_RANDOM, dtype=np.uint64, endpoint=True)]
    for r in roots:
        xs += [r * r, max(r * r - 1, 0)]
    for x in xs:
        _cmp_isqrt(clib, min(x, U64_MAX))


@HYP
@given(x=st.integers(0, U64_MAX))
def test_isqrt_hypothesis(clib, x):
    _cmp_isqrt(clib, x)


# ---------------------------------------------------------------------------
# interp_u
# ---------------------------------------------------------------------------


def _interp_exact(table, x, k):
    n = len(table)
    if x < 0:
        return table[0]
    i = x >> k
    if i >= n - 1:
        return table[-1]
    f = x & ((1 << k) - 1)
    return table[i] + math.floor(Fraction((table[i + 1] - table[i]) * f, 1 << k) + Fraction(1, 2))


def _cmp_interp(clib, ctab, table, x, k):
    r = fx.interp_u(table, len(table), x, k)
    assert clib.lib.w_interp_u(ctab, len(table), x, k) == r == _interp_exact(table, x, k), (x, k)
    return r


def test_interp_edges(clib):
    tables = [
        [I32_MIN, I32_MAX, I32_MIN, I32_MAX],
        [I32_MAX, I32_MIN],
        [5],
        [0, 1, 2, 4, 8, -8],
        [I32_MAX, I32_MAX - 1, 0, -1, I32_MIN + 1, I32_MIN],
    ]
    for table in tables:
        ctab = clib.ffi.new("int32_t[]", table)
        for k in [0, 1, 2, 15, 29, 30]:
            xs = set(E32)
            for i in range(len(table) + 1):
                base = i << k
                for d in (-1, 0, 1, 1 << max(k - 1, 0)):
                    if I32_MIN <= base + d <= I32_MAX:
                        xs.add(base + d)
            for x in xs:
                _cmp_interp(clib, ctab, table, x, k)
    # fewer points than the array holds
    ctab = clib.ffi.new("int32_t[]", [0, 100, 1000])
    assert clib.lib.w_interp_u(ctab, 2, 7, 1) == fx.interp_u([0, 100, 1000], 2, 7, 1) == 100
    assert clib.lib.w_interp_u(ctab, 0, 7, 1) == 0  # C: n_points < 1 -> 0
    with pytest.raises(ValueError):
        fx.interp_u([0, 1], 0, 0, 0)


def test_interp_random(clib):
    rng = rng_for("interp")
    for _ in range(60):
        n = int(rng.integers(1, 40))
        table = [int(v) for v in rng.integers(I32_MIN, I32_MAX, size=n, endpoint=True)]
        if rng.integers(0, 2):
            table = [v >> int(rng.integers(0, 31)) for v in table]
        k = int(rng.integers(0, 31))
        ctab = clib.ffi.new("int32_t[]", table)
        span = min(I32_MAX, n << k)
        xs = rng.integers(-(span >> 4) - 1, span, size=60, endpoint=True)
        for x in xs:
            _cmp_interp(clib, ctab, table, int(x), k)


@st.composite
def interp_args(draw, monotone=False):
    table = draw(st.lists(i32s, min_size=1, max_size=12))
    if monotone:
        table = sorted(table)
    k = draw(st.integers(0, 30))
    x = draw(st.one_of(i32s, st.integers(-2, min(I32_MAX, (len(table) + 1) << k))))
    return table, x, k


@HYP
@given(args=interp_args())
def test_interp_hypothesis(clib, args):
    table, x, k = args
    _cmp_interp(clib, clib.ffi.new("int32_t[]", table), table, x, k)


@HYP
@given(table=st.lists(i32s, min_size=1, max_size=12), k=st.integers(0, 30))
def test_interp_exact_at_points(clib, table, k):
    ctab = clib.ffi.new("int32_t[]", table)
    for i, v in enumerate(table):
        x = i << k
        if x <= I32_MAX:
            assert _cmp_interp(clib, ctab, table, x, k) == v


@HYP
@given(args=interp_args(monotone=True), data=st.data())
def test_interp_monotone(clib, args, data):
    table, x1, k = args
    x2 = data.draw(st.integers(x1, I32_MAX))
    ctab = clib.ffi.new("int32_t[]", table)
    y1 = _cmp_interp(clib, ctab, table, x1, k)
    y2 = _cmp_interp(clib, ctab, table, x2, k)
    assert y1 <= y2
    if x1 >= 0 and (x1 >> k) < len(table) - 1:
        i = x1 >> k
        assert table[i] <= y1 <= table[i + 1]


def test_interp_monotone_dense():
    """Every input of a few segments, steep and shallow slopes."""
    table = [-(1 << 30), -5, -5, 3, 1 << 30, I32_MAX]
    for k in (0, 3, 7):
        ys = [fx.interp_u(table, len(table), x, k) for x in range(-3, (len(table) << k) + 3)]
        assert all(a <= b for a, b in zip(ys, ys[1:]))


# ---------------------------------------------------------------------------
# exp(-x) table
# ---------------------------------------------------------------------------

EXP_CASES = [
    # frac_bits, k, n_points
    (16, 12, 129),   # h = 1/16, 8 units of x, LSB ~1.5e-5
    (16, 14, 33),    # h = 1/4: interpolation error dominates
    (12, 4, 257),    # h = 1/256: rounding dominates
    (24, 20, 129),   # 2**27 + 1 inputs: subsampled path
    (30, 27, 16),    # Q30, h = 1/8, x up to ~1.9
    (8, 0, 300),     # k = 0: table only
]


@pytest.mark.parametrize("frac_bits,k,n_points", EXP_CASES)
def test_exp_table_error_bound(frac_bits, k, n_points):
    table = fx.exp_neg_table(frac_bits, k, n_points)
    assert len(table) == n_points
    assert table[0] == 1 << frac_bits
    assert all(a >= b for a, b in zip(table, table[1:]))
    for i in (0, 1, n_points // 2, n_points - 1):
        exact = math.exp(-(i << k) / 2 ** frac_bits) * 2 ** frac_bits
        assert abs(table[i] - exact) <= 0.5
    h = 2.0 ** k / 2.0 ** frac_bits          # breakpoint spacing, real units
    max_f2 = math.exp(-0.0)                  # max |d2/dx2 exp(-x)| on [0, X]
    lsb = 2.0 ** -frac_bits
    bound = h * h / 8.0 * max_f2 + lsb
    err = fx.exp_neg_max_error(frac_bits, k, n_points)
    assert err <= bound + 2.0 ** -50, (err, bound)
    if k >= 1:
        # the first segment's midpoint alone has error >= h^2/8 * min f'' - 1 LSB
        floor_bound = h * h / 8.0 * math.exp(-h) - lsb
        assert err >= floor_bound, (err, floor_bound)


def test_exp_neg_q_matches_interp_and_vectorised(clib):
    frac, k, n = 16, 12, 129
    table = fx.exp_neg_table(frac, k, n)
    ctab = clib.ffi.new("int32_t[]", list(table))
    rng = rng_for("exp")
    xs = np.concatenate([rng.integers(-100, (n + 2) << k, size=2000), np.arange(0, 3 << k)])
    vec = fx._interp_u_vec(np.asarray(table, dtype=np.int64), np.clip(xs, 0, None).astype(np.int64), k)
    for x, yv in zip(xs, vec):
        x = int(x)
        y = fx.exp_neg_q(x, frac, k, table)
        assert y == clib.lib.w_interp_u(ctab, n, x, k)
        if x >= 0:
            assert y == int(yv)
    assert fx.exp_neg_q(0, frac, k, table) == 1 << frac
    with pytest.raises(ValueError):
        fx.exp_neg_q(0, frac + 1, k, table)
    with pytest.raises(ValueError):
        fx.exp_neg_table(16, 20, 4096)  # last point beyond int32


# ---------------------------------------------------------------------------
# Q formats
# ---------------------------------------------------------------------------


def _fits(lo, hi, margin, frac):
    big = max(abs(Fraction(lo)), abs(Fraction(hi))) * Fraction(margin)
    return big * (1 << frac) < Fraction(2 ** 32 - 1, 2)


def test_format_for_range_examples():
    assert fx.format_for_range(-1.0, 1.0).frac_bits == 30
    assert fx.format_for_range(0.0, 2.0).frac_bits == 29
    assert fx.format_for_range(-100.0, 100.0).frac_bits == 24
    assert fx.format_for_range(-100.0, 100.0, margin=2.0).frac_bits == 23
    assert fx.format_for_range(0.0, 0.1, max_frac=31).frac_bits == 31
    assert fx.format_for_range(0.0, 1e-12).frac_bits == 30
    assert fx.format_for_range(-3.0, 1.0).frac_bits == 29
    assert fx.format_for_range(0, 2 ** 31 - 1).frac_bits == 0
    q = fx.format_for_range(-10.0, 5.0)
    assert (q.lo, q.hi) == (-10.0, 5.0) and q.fits_int32()


@pytest.mark.parametrize("lo,hi,kw", [
    (-3e9, 3e9, {}),
    (0.0, 2.0 ** 31, {}),
    (0.0, 2.0 ** 31 - 0.25, {}),   # would round to 2**31
    (-1.5e9, 1.0, {"margin": 2.0}),
    (0.0, 1000.0, {"min_frac": 22}),
])
def test_format_for_range_refuses(lo, hi, kw):
    with pytest.raises(ValueError) as ei:
        fx.format_for_range(lo, hi, **kw)
    assert repr(lo) in str(ei.value) and repr(hi) in str(ei.value)


@HYP
@given(
    a=st.floats(-1e10, 1e10, allow_nan=False),
    b=st.floats(-1e10, 1e10, allow_nan=False),
    margin=st.sampled_from([1.0, 1.25, 2.0, 3.7]),
)
def test_format_for_range_is_largest(a, b, margin):
    lo, hi = min(a, b), max(a, b)
    try:
        q = fx.format_for_range(lo, hi, margin=margin)
    except ValueError:
        assert not _fits(lo, hi, margin, 0)
        return
    assert _fits(lo, hi, margin, q.frac_bits)
    assert q.frac_bits == 30 or not _fits(lo, hi, margin, q.frac_bits + 1)
    assert q.fits_int32()
    for v in (lo, hi):
        code = q.to_int(v)
        assert abs(q.to_real(code) - v) <= q.lsb / 2


def test_qformat_methods():
    q = fx.QFormat(16, -10.0, 10.0)
    assert q.lsb == 2.0 ** -16
    assert q.to_int(1.0) == 65536
    assert q.to_int(0.5 / 65536) == 1          # half away from zero
    assert q.to_int(-0.5 / 65536) == -1
    assert q.to_int(0.49 / 65536) == 0
    assert q.to_int(-1.5 / 65536) == -2
    assert q.to_real(-65536 * 3) == -3.0
    assert q.fits_int32()
    assert q.to_int(32767.99998) == I32_MAX
    with pytest.raises(ValueError, match="40000"):
        q.to_int(40000.0)
    with pytest.raises(ValueError, match="nan"):
        q.to_int(float("nan"))
    assert not fx.QFormat(16, -1.0, 40000.0).fits_int32()
    assert fx.QFormat(0, -(2.0 ** 31), 0.0).fits_int32()
    with pytest.raises(ValueError):
        fx.QFormat(32, 0.0, 1.0)
    with pytest.raises(ValueError):
        fx.QFormat(8, 1.0, 0.0)


# ---------------------------------------------------------------------------
# run-time gains: gain_q / abcq_gain, f32_in_box / abcq_f32_in_box
# ---------------------------------------------------------------------------
FINITE_BITS = st.integers(0, 0x7F7FFFFF)            # every finite float32 >= 0


@HYP
@given(bits=FINITE_BITS, power=st.sampled_from([1, 2, -1]), cq=st.integers(2**30, 2**31 - 1),
       fc=st.integers(0, 62), frac=st.integers(0, 62))
def test_gain_q_matches_c(clib, bits, power, cq, fc, frac):
    assert clib.lib.w_gain(bits, power, cq, fc, frac) == fx.gain_q(bits, power, cq, fc, frac)


@HYP
@given(x=st.floats(1e-6, 1e4), c=st.floats(1e-9, 1e3), power=st.sampled_from([1, 2, -1]))
def test_gain_q_is_the_rounded_real_value(x, c, power):
    """Where nothing saturates, gain_q is round(c v^p 2^frac) (half an LSB) for v the float32 of x and
    c its 31-bit rounding; for p = 2 within 2 LSB (m^2 is rounded to 2^17 first: 2^-30 relative)."""
    bits = fx.f32_bits_of(x)
    v = Fraction(fx.f32_value(bits))
    cq, fc = fx.factor_q(c)
    cc = Fraction(cq, 2**fc)
    assert abs(cc - Fraction(c)) <= Fraction(c) * 2**-30
    exact = cc * v**power
    frac = max(0, min(62, 29 - math.ceil(math.log2(float(exact)))))
    q = fx.gain_q(bits, power, cq, fc, frac)
    if q == I32_MAX or (power == -1 and not 0 <= frac - fc - ((bits >> 23) - 150) <= 32):
        return
    assert abs(q - exact * 2**frac) <= (2 if power == 2 else Fraction(1, 2))


@HYP
@given(b=st.integers(0, U32_MAX), lo=st.floats(width=32, allow_nan=False, allow_infinity=False),
       hi=st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_f32_in_box_is_the_float_comparison(clib, b, lo, hi):
    lo_b, hi_b = fx.f32_bits_of(lo), fx.f32_bits_of(hi)
    v = fx.f32_value(b)
    want = math.isfinite(v) and lo <= v <= hi
    assert fx.f32_in_box(b, lo_b, hi_b) == want
    assert bool(clib.lib.w_f32_in_box(b, lo_b, hi_b)) == want


# ---------------------------------------------------------------------------
# the fast form's extra primitives (abc_fixed.h): shr_round32, mul_q_fit, interp_u31
# ---------------------------------------------------------------------------


def test_shr_round32_is_shr_round(clib):
    rng = rng_for("shr_round32")
    xs = E32 + spread_ints(rng, 31, N_RANDOM)
    for x in xs:
        x = clip(x, I32_MIN, I32_MAX)
        for n in range(0, 63):
            assert clib.lib.w_shr_round32(x, n) == fx.shr_round(x, n), (x, n)


def test_mul_q_fit_is_mul_q_where_it_fits(clib):
    rng = rng_for("mul_q_fit")
    a_s = E32_SMALL + spread_ints(rng, 31, N_RANDOM)
    b_s = E32_SMALL + spread_ints(rng, 31, N_RANDOM)
    checked = 0
    for i, a in enumerate(a_s):
        a = clip(a, I32_MIN, I32_MAX)
        b = clip(b_s[i % len(b_s)], I32_MIN, I32_MAX)
        for n in SHIFTS:
            c = fx.SatCounter()
            r = fx.mul_q(a, b, n, c)
            if c.count == 0:  # the operation did not clamp: the plain form is the same
                assert clib.lib.w_mul_q_fit(a, b, n) == r, (a, b, n)
                checked += 1
    assert checked > N_RANDOM


def test_interp_u16_is_interp_u_on_the_shifted_table(clib):
    """The uint16 table interpolation (values << s, x >= 0) against interp_u on the shifted values:
    random uint16 tables, decreasing like an exp(-x) table."""
    rng = rng_for("interp_u16")
    cases = []
    for s_ in (0, 1, 15):
        t = sorted((int(v) for v in rng.integers(0, 1 << 16, size=40)), reverse=True)
        cases.append((t, int(rng.integers(0, 16)), s_))
    for t16, k, s_ in cases:
        full = [v << s_ for v in t16]
        ctab = clib.ffi.new("uint16_t[]", t16)
        n = len(t16)
        xs = [i << k for i in range(n)] + [(i << k) - 1 for i in range(1, n)] + [0, I32_MAX]
        xs += [int(v) for v in rng.integers(0, min(I32_MAX, (n + 1) << k), size=N_RANDOM, endpoint=True)]
        for x in xs:
            assert clib.lib.w_interp_u16(ctab, n, x, k, s_) == fx.interp_u(full, n, x, k), (x, k, s_)


def test_div_q_near_the_32_bit_quotient_limit(clib):
    """abcq_div_q's fast form divides in 32 bits when the quotient fits (abcq_divlu) and in 64
    otherwise: quotients on both sides of 2^32, divisors of every length."""
    rng = rng_for("divlu")
    for _ in range(N_RANDOM):
        den = int(rng.integers(1, I32_MAX, endpoint=True)) >> int(rng.integers(0, 31))
        den = max(den, 1)
        for target in (1 << 31, (1 << 32) - 1, 1 << 32, int(rng.integers(1, 1 << 40))):
            num = min(target * den, (1 << 62) - 1)
            for n in (0, 1):
                num_n = num >> n
                for sgn in (1, -1):
                    pair = Pair(clib.ffi)
                    got = clib.lib.w_div_q(sgn * num_n, den, n, pair.c)
                    assert got == fx.div_q(sgn * num_n, den, n, pair.py), (sgn * num_n, den, n)
                    pair.check((num_n, den, n))

