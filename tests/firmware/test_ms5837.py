"""Host tests of the portable MS5837 driver (firmware_stm32/app/ms5837.c).

The driver is built into a cffi extension with the project's strict warning set and
UBSan (any undefined behaviour aborts the run), then checked against:

* the datasheets' worked examples (TE MS5837-30BA REV C2, MS5837-02BA REV A8);
* an independent Python implementation of the datasheet formulas (Python ints, ``//``);
* the project's one Python CRC4 (host/ms5837_model.py) on random PROMs and the datasheet's
  worked-example calibrations;
* the project's one Python model of the chip on the bus (host/ms5837_model.py, also behind the
  firmware's host port): ADC reads 0 when read early or twice, every datasheet rule it breaks
  recorded as a violation, and faults injected.
"""

import os
import random
import re
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from host.ms5837_model import MS5837Model, crc4
from host.ms5837_model import make_prom as model_make_prom

cffi = pytest.importorskip("cffi")

APP_DIR = Path(__file__).resolve().parents[2] / "firmware_stm32" / "app"
DRIVER_C = APP_DIR / "ms5837.c"

STRICT_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wshadow", "-Wconversion", "-Werror"]
# Python's own CFLAGS carry -fwrapv, which would make signed overflow defined and hide it
# from UBSan: -fno-wrapv (later on the command line) restores the C semantics.
UBSAN_FLAGS = ["-fsanitize=undefined", "-fno-sanitize-recover", "-fno-wrapv"]

# what the driver's header does not declare: UBSan's death hook and the fake bus's callbacks (the rest of
# the cffi declarations is cut from ms5837.h and abc_bus.h by host.cbuild.build_c)
CDEF_EXTRA = r"""
void __sanitizer_set_death_callback(void (*callback)(void));
extern "Python" void ubsan_died(void);
extern "Python" int fake_bus_write(void *, uint8_t, const uint8_t *, size_t);
extern "Python" int fake_bus_read(void *, uint8_t, uint8_t *, size_t);
"""

# Independent copies of the datasheet constants (docs/sources.md, "MS5837"), not read from the driver: ADC conversion time
# (max) per OSR and the I2C address 0x76, from TE Connectivity's MS5837-30BA datasheet REV C2
# (OSR 256..4096) and MS5837-02BA datasheet REV A8 (also OSR 8192).
V30, V02 = 0, 1
CONV_MAX_US = {0: 600, 1: 1170, 2: 2280, 3: 4540, 4: 9040, 5: 18080}
ADDR = 0x76
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


# --------------------------------------------------------------------------------------------
# Build
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def drv(request):
    """(ffi, lib) of the driver built with the strict flags and UBSan."""
    from host.cbuild import build_c

    mod = build_c("ms5837_test", [APP_DIR / "abc_bus.h", APP_DIR / "ms5837.h"], [DRIVER_C], STRICT_FLAGS + UBSAN_FLAGS,
                  link_flags=["-fsanitize=undefined"], cdef_extra=CDEF_EXTRA,
                  preamble="void __sanitizer_set_death_callback(void (*callback)(void));\n")
    ffi, lib = mod.ffi, mod.lib

    @ffi.def_extern(name="fake_bus_write")
    def _write(ctx, addr7, buf, n):
        rig = ffi.from_handle(ctx)
        rc = rig.guarded(rig.fake.write, addr7, bytes(ffi.buffer(buf, n)))
        return -3 if rc is None else rc

    @ffi.def_extern(name="fake_bus_read")
    def _read(ctx, addr7, buf, n):
        rig = ffi.from_handle(ctx)
        rc, data = rig.guarded(rig.fake.read, addr7, n) or (-3, b"")
        if rc == 0:
            ffi.memmove(buf, data, n)
        return rc

    # UBSan ends the process on its first finding (-fno-sanitize-recover), and pytest's output
    # capture would swallow its message: print the captured report, then abort so that the
    # faulthandler also names the test.
    @ffi.def_extern(name="ubsan_died")
    def _ubsan_died():
        try:
            capman = request.config.pluginmanager.getplugin("capturemanager")
            capman.suspend_global_capture(in_=False)
            _out, err = capman.read_global_capture()
            sys.stderr.write("\nUndefined behaviour in the MS5837 driver:\n" + err + "\n")
            sys.stderr.flush()
        finally:
            os.abort()

    lib.__sanitizer_set_death_callback(lib.ubsan_died)
    return ffi, lib


# --------------------------------------------------------------------------------------------
# Independent Python reference (datasheet formulas with Python ints; // is floor division)
# --------------------------------------------------------------------------------------------
def ref_compensate(variant, prom, d1, d2, second_order=True):
    C1, C2, C3, C4, C5, C6 = prom[1:7]
    dT = d2 - C5 * 2**8
    TEMP = 2000 + dT * C6 // 2**23
    if variant == V30:
        OFF = C2 * 2**16 + (C4 * dT) // 2**7
        SENS = C1 * 2**15 + (C3 * dT) // 2**8
        pdiv = 2**13
    else:
        OFF = C2 * 2**17 + (C4 * dT) // 2**6
        SENS = C1 * 2**16 + (C3 * dT) // 2**7
        pdiv = 2**15
    P = (d1 * SENS // 2**21 - OFF) // pdiv
    Ti = OFFi = SENSi = 0
    if second_order:
        if variant == V30:
            if TEMP < 2000:
                Ti = 3 * dT**2 // 2**33
                OFFi = 3 * (TEMP - 2000) ** 2 // 2
                SENSi = 5 * (TEMP - 2000) ** 2 // 2**3
                if TEMP < -1500:
                    OFFi += 7 * (TEMP + 1500) ** 2
                    SENSi += 4 * (TEMP + 1500) ** 2
            else:
                Ti = 2 * dT**2 // 2**37
                OFFi = (TEMP - 2000) ** 2 // 2**4
                SENSi = 0
        else:
            if TEMP < 2000:
                Ti = 11 * dT**2 // 2**35
                OFFi = 31 * (TEMP - 2000) ** 2 // 2**3
                SENSi = 63 * (TEMP - 2000) ** 2 // 2**5
    TEMP2 = TEMP - Ti
    P2 = (d1 * (SENS - SENSi) // 2**21 - (OFF - OFFi)) // pdiv
    # The driver promises these fit their C types for every 24-bit D1/D2 and 16-bit C1..C6.
    for v in (dT, TEMP, P, Ti, TEMP2, P2, P2 * (10 if variant == V30 else 1)):
        assert INT32_MIN <= v <= INT32_MAX
    for v in (OFF, SENS, OFFi, SENSi, d1 * (SENS - SENSi)):
        assert INT64_MIN <= v <= INT64_MAX
    return {
        "dt": dT, "temp1": TEMP, "off1": OFF, "sens1": SENS, "p1_raw": P,
        "ti": Ti, "offi": OFFi, "sensi": SENSi,
        "temp_centi_c": TEMP2, "p_raw": P2, "pressure_pa": P2 * (10 if variant == V30 else 1),
        "d1": d1, "d2": d2,
    }


RESULT_FIELDS = ("dt", "temp1", "off1", "sens1", "p1_raw", "ti", "offi", "sensi",
                 "temp_centi_c", "p_raw", "pressure_pa", "d1", "d2")


def as_dict(res):
    return {f: int(getattr(res, f)) for f in RESULT_FIELDS}


def c_compensate(drv, variant, prom, d1, d2, second_order=True):
    ffi, lib = drv
    out = ffi.new("ms5837_result_t *")
    fn = lib.ms5837_compensate if second_order else lib.ms5837_compensate_first_order
    fn(variant, list(prom) + [0] * (8 - len(prom)), d1, d2, out)
    return as_dict(out)


def make_prom(rng, c=None, product=None):
    c = list(c) if c is not None else [rng.randrange(1, 65536) for _ in range(6)]
    product = rng.randrange(0, 4096) if product is None else product
    prom = [product & 0x0FFF] + c + [0]
    prom[0] |= crc4(prom) << 12
    return prom


def round_half_away(fr):
    n, d = abs(fr.numerator), fr.denominator
    q, r = divmod(n, d)
    if 2 * r >= d:
        q += 1
    return q if fr >= 0 else -q


def ref_depth_um(p, s, rho):
    return round_half_away(Fraction((p - s) * 10**6 * 100000, rho * 980665))


# --------------------------------------------------------------------------------------------
# Build hygiene
# --------------------------------------------------------------------------------------------
def test_sources_use_only_allowed_headers():
    allowed = {"<stdint.h>", "<stddef.h>", "<stdbool.h>", '"ms5837.h"', '"abc_bus.h"'}
    for name in ("ms5837.c", "ms5837.h", "abc_bus.h"):
        text = (APP_DIR / name).read_text()
        incs = {ln.split(None, 1)[1].strip() for ln in text.splitlines()
                if ln.strip().startswith("#include")}
        assert incs <= allowed, (name, incs - allowed)
        code = re.sub(r"/\*.*?\*/|//[^\n]*", " ", text, flags=re.S)
        for word in ("float", "double", "malloc", "calloc", "free", "alloca"):
            assert not re.search(r"\b%s\b" % word, code), (name, word)


def test_strict_standalone_compile_no_fp_bounded_stack(tmp_path):
    """-pedantic C99, no FP registers at all, and a bounded (non-recursive) stack."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc not found")
    args = [gcc, *STRICT_FLAGS, "-pedantic", "-Wsign-conversion", "-Wcast-qual", "-Wundef",
            "-Wstrict-prototypes", "-Wmissing-prototypes", "-Wvla", "-O2", "-I", str(APP_DIR)]
    if sys.platform.startswith("linux") and "x86_64" in subprocess.run(
            [gcc, "-dumpmachine"], capture_output=True, text=True).stdout:
        args += ["-mgeneral-regs-only"]
    args += ["-Wstack-usage=256", "-c", str(DRIVER_C), "-o", str(tmp_path / "m.o")]
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_cortex_m4_compile_if_toolchain_present(tmp_path):
    gcc = shutil.which("arm-none-eabi-gcc")
    if gcc is None:
        pytest.skip("arm-none-eabi-gcc not installed")
    r = subprocess.run([gcc, *STRICT_FLAGS, "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft",
                        "-O2", "-I", str(APP_DIR), "-c", str(DRIVER_C), "-o",
                        str(tmp_path / "m4.o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


# --------------------------------------------------------------------------------------------
# Datasheet worked examples
# --------------------------------------------------------------------------------------------
PROM_30BA_EXAMPLE = [0, 34982, 36352, 20328, 22354, 26646, 26146, 0]
PROM_02BA_EXAMPLE = [0, 46372, 43981, 29059, 27842, 31553, 28165, 0]


def test_worked_example_30ba_first_order(drv):
    r = c_compensate(drv, V30, PROM_30BA_EXAMPLE, 4958179, 6815414, second_order=False)
    assert r["dt"] == -5962
    assert r["temp1"] == 1981            # floor; C truncation would give 1982
    assert r["off1"] == 2381323464       # datasheet prints 2381326464, which does not recompute
    assert r["sens1"] == 1145816755
    assert r["p1_raw"] == 39998          # 3999.8 mbar
    assert (r["temp_centi_c"], r["p_raw"], r["pressure_pa"]) == (1981, 39998, 399980)
    assert (r["ti"], r["offi"], r["sensi"]) == (0, 0, 0)


def test_worked_example_30ba_second_order(drv):
    r = c_compensate(drv, V30, PROM_30BA_EXAMPLE, 4958179, 6815414)
    assert (r["dt"], r["temp1"], r["off1"], r["sens1"], r["p1_raw"]) == (
        -5962, 1981, 2381323464, 1145816755, 39998)
    assert (r["ti"], r["offi"], r["sensi"]) == (0, 541, 225)
    assert r == ref_compensate(V30, PROM_30BA_EXAMPLE, 4958179, 6815414)


def test_worked_example_02ba(drv):
    for second in (False, True):
        r = c_compensate(drv, V02, PROM_02BA_EXAMPLE, 6465444, 8077636, second_order=second)
        assert (r["dt"], r["temp1"], r["off1"], r["sens1"], r["p1_raw"]) == (
            68, 2000, 5764707214, 3039050829, 110002)
        # TEMP = 2000 is not < 2000: no second-order correction on the 02BA.
        assert (r["temp_centi_c"], r["p_raw"], r["pressure_pa"]) == (2000, 110002, 110002)


def test_truncation_trap_is_real():
    """The 30BA example tells floor from C truncation: the reference must use floor."""
    dT, C6 = -5962, 26146
    assert 2000 + int(dT * C6 / 2**23) == 1982
    assert 2000 + dT * C6 // 2**23 == 1981


def test_d1_d2_are_masked_to_24_bits(drv):
    a = c_compensate(drv, V30, PROM_30BA_EXAMPLE, 4958179 | 0xFF000000, 6815414 | 0x7F000000)
    assert a == c_compensate(drv, V30, PROM_30BA_EXAMPLE, 4958179, 6815414)


def test_unknown_variant_gives_zero_result(drv):
    assert set(c_compensate(drv, 7, PROM_30BA_EXAMPLE, 4958179, 6815414).values()) == {0}


# --------------------------------------------------------------------------------------------
# Against the independent reference
# --------------------------------------------------------------------------------------------
def _temp_boundary_d2(c5, c6, temp_target):
    """D2 giving first-order TEMP == temp_target exactly (C6 < 2^16 << 2^23, so reachable)."""
    dT = -((-(temp_target - 2000) * 2**23) // c6)   # ceil
    return c5 * 256 + dT


def _cases(seed, n):
    rng = random.Random(seed)
    cases = []
    for _ in range(n):                      # 1: anything the 24/16-bit fields allow
        cases.append(([0] + [rng.randrange(65536) for _ in range(6)] + [0],
                      rng.randrange(2**24), rng.randrange(2**24)))
    for _ in range(n):                      # 2: plausible sensors, -45..+90 degC
        c = [0] + [int(x * rng.uniform(0.8, 1.2)) for x in PROM_30BA_EXAMPLE[1:7]] + [0]
        t = rng.randrange(-4500, 9000)
        d2 = _temp_boundary_d2(c[5], c[6], t) + rng.randrange(-300, 300)
        cases.append((c, rng.randrange(2**22, 2**24), min(max(d2, 0), 2**24 - 1)))
    for _ in range(n // 4):                 # 3: exactly on and next to the band edges
        c = [0] + [rng.randrange(1000, 65536) for _ in range(6)] + [0]
        c[5] = rng.randrange(20000, 40000)
        c[6] = rng.choice([rng.randrange(1, 64), rng.randrange(64, 65536)])  # small C6: big dT
        for t in (1999, 2000, 2001, -1499, -1500, -1501):
            d2 = _temp_boundary_d2(c[5], c[6], t)
            if 0 <= d2 < 2**24:
                cases.append((c, rng.randrange(2**24), d2))
    corners = [0, 1, 2**24 - 1]             # 4: corners
    for cval in (0, 1, 65535):
        for d1 in corners:
            for d2 in corners:
                cases.append(([0] + [cval] * 6 + [0], d1, d2))
                cases.append(([0, 65535, 0, 65535, 0, 0, 65535, 0], d1, d2))
                cases.append(([0, 0, 65535, 0, 65535, 65535, 65535, 0], d1, d2))
    return cases


@pytest.mark.parametrize("variant", [V30, V02], ids=["30BA", "02BA"])
def test_random_against_reference(drv, variant):
    cases = _cases(1234 + variant, 2500)
    bands = {"below_-15C": 0, "-15C_to_20C": 0, "above_20C": 0, "dT_over_46340": 0}
    for prom, d1, d2 in cases:
        for second in (False, True):
            ref = ref_compensate(variant, prom, d1, d2, second)
            got = c_compensate(drv, variant, prom, d1, d2, second)
            assert got == ref, (prom, d1, d2, second)
        t = ref["temp1"]
        bands["below_-15C" if t < -1500 else "-15C_to_20C" if t < 2000 else "above_20C"] += 1
        bands["dT_over_46340"] += abs(ref["dt"]) > 46340
    assert min(bands.values()) > 200, bands


@settings(max_examples=6 * settings.default.max_examples, deadline=None)   # 600 by default
@given(variant=st.sampled_from([V30, V02]),
       c=st.lists(st.integers(0, 65535), min_size=6, max_size=6),
       d1=st.integers(0, 2**24 - 1), d2=st.integers(0, 2**24 - 1),
       second=st.booleans())
def test_hypothesis_against_reference(drv, variant, c, d1, d2, second):
    prom = [0] + c + [0]
    assert c_compensate(drv, variant, prom, d1, d2, second) == ref_compensate(
        variant, prom, d1, d2, second)


# --------------------------------------------------------------------------------------------
# CRC4
# --------------------------------------------------------------------------------------------
def test_crc4_matches_driver_on_random_proms_and_the_datasheet_examples(drv):
    """host.ms5837_model.crc4, the one Python CRC4, equals the driver's ms5837_crc4."""
    ffi, lib = drv
    rng = random.Random(7)
    proms = [[rng.randrange(65536) for _ in range(8)] for _ in range(3000)]
    proms += [PROM_30BA_EXAMPLE, PROM_02BA_EXAMPLE, [0] * 8, [0xFFFF] * 8]
    for prom in proms:
        arr = ffi.new("uint16_t[8]", prom)
        assert crc4(prom) == lib.ms5837_crc4(arr), prom
        assert list(arr) == prom          # input not modified
    # the datasheets' worked-example calibrations C1..C6 (MS5837-30BA REV C2, MS5837-02BA REV A8)
    assert (crc4(PROM_30BA_EXAMPLE), crc4(PROM_02BA_EXAMPLE)) == (2, 8)
    for c, product in ((PROM_30BA_EXAMPLE[1:7], 0x1A), (PROM_02BA_EXAMPLE[1:7], 0x15)):
        prom = model_make_prom(tuple(c), product) + [0]         # what the chip model holds
        assert lib.ms5837_prom_valid(prom) and lib.ms5837_crc4(prom) == prom[0] >> 12


def test_crc_accepts_valid_prom_and_rejects_every_single_bit_flip(drv):
    ffi, lib = drv
    rng = random.Random(99)
    for _ in range(20):
        prom = make_prom(rng)
        assert lib.ms5837_prom_valid(prom)
        assert lib.ms5837_crc4(prom) == prom[0] >> 12
        # word 7 is not part of the CRC
        assert lib.ms5837_prom_valid(prom[:7] + [rng.randrange(65536)])
        flips = 0
        for word in range(7):
            for bit in range(16):
                bad = list(prom)
                bad[word] ^= 1 << bit
                assert not lib.ms5837_prom_valid(bad), (word, bit)
                flips += 1
        assert flips == 112
        for nib in range(16):                 # every wrong CRC nibble itself
            bad = list(prom)
            bad[0] = (nib << 12) | (prom[0] & 0x0FFF)
            assert lib.ms5837_prom_valid(bad) == (nib == prom[0] >> 12)


# --------------------------------------------------------------------------------------------
# Depth
# --------------------------------------------------------------------------------------------
def test_depth_one_metre_fresh_water(drv):
    _, lib = drv
    s = 101325
    rho_g = Fraction(997) * Fraction(980665, 100000)          # 9777.23005 Pa per metre
    # 1 m is 9777.23 Pa: the nearest integer pressure is 0.23 Pa (24 um) short of it.
    d = lib.ms5837_depth_um(s + round(rho_g), s, 997)
    assert d == ref_depth_um(s + round(rho_g), s, 997) == 999976
    assert abs(d - 1_000_000) <= 24
    # at 100 m the Pa quantisation is 0.005 Pa: 1 m per metre to within 1 um
    d100 = lib.ms5837_depth_um(s + round(100 * rho_g), s, 997)
    assert abs(d100 - 100_000_000) <= 1
    for k in range(1, 201):          # every whole metre to 200 m within the Pa quantisation
        p = s + round(k * rho_g)
        got = lib.ms5837_depth_um(p, s, 997)
        assert got == ref_depth_um(p, s, 997)
        assert abs(Fraction(got) - k * 10**6) <= Fraction(10**6, 2) / rho_g + Fraction(1, 2)


def test_depth_sign_rounding_and_limits(drv):
    _, lib = drv
    assert lib.MS5837_RHO_FRESH == 997 and lib.MS5837_RHO_SEA == 1029
    assert lib.ms5837_depth_um(101325, 101325, 997) == 0
    assert lib.ms5837_depth_um(101325 - 9777, 101325, 997) == -999976      # above the surface
    # exact halves: rho = 4096, dP = 196133 Pa gives 4882812.5 um
    assert lib.ms5837_depth_um(196133, 0, 4096) == 4882813
    assert lib.ms5837_depth_um(-196133, 0, 4096) == -4882813
    assert lib.ms5837_depth_um(196133 * 3, 0, 4096) == 14648438             # 14648437.5
    # saturation and the invalid-density sentinel (never a valid depth)
    assert lib.ms5837_depth_um(INT32_MAX, INT32_MIN, 1) == INT32_MAX
    assert lib.ms5837_depth_um(INT32_MIN, INT32_MAX, 1) == -INT32_MAX
    assert lib.ms5837_depth_um(1000, 0, 0) == lib.MS5837_DEPTH_INVALID == INT32_MIN
    # sea water is shallower for the same pressure
    assert lib.ms5837_depth_um(201325, 101325, 1029) < lib.ms5837_depth_um(201325, 101325, 997)


def test_depth_random_against_exact_rational(drv):
    _, lib = drv
    rng = random.Random(5)
    pts = [(INT32_MAX, INT32_MIN, 65535), (INT32_MIN, INT32_MAX, 65535),
           (INT32_MAX, 0, 65535), (2**31 - 1, -1, 1000)]
    for _ in range(4000):
        s = rng.randrange(60000, 110000)
        p = s + rng.randrange(-200000, 3_500_000)
        pts.append((p, s, rng.choice([997, 1029, 1000, 1, 65535, rng.randrange(1, 65536)])))
    for _ in range(500):
        pts.append((rng.randrange(INT32_MIN, INT32_MAX + 1), rng.randrange(INT32_MIN, INT32_MAX + 1),
                    rng.randrange(1, 65536)))
    for p, s, rho in pts:
        ref = ref_depth_um(p, s, rho)
        ref = max(-INT32_MAX, min(INT32_MAX, ref))
        assert lib.ms5837_depth_um(p, s, rho) == ref, (p, s, rho)


# --------------------------------------------------------------------------------------------
# Timing table
# --------------------------------------------------------------------------------------------
def test_conversion_and_cycle_times(drv):
    _, lib = drv
    m = lib.MS5837_CONV_MARGIN_US
    assert 0 <= m <= 500
    for osr, t in CONV_MAX_US.items():
        assert lib.ms5837_conv_time_us(osr) == t
        assert lib.ms5837_cycle_time_us(osr) == 2 * (t + m)
    assert lib.ms5837_conv_time_us(6) == 0xFFFFFFFF
    assert lib.ms5837_cycle_time_us(6) == 0xFFFFFFFF   # an invalid OSR can never be "fast enough"


# --------------------------------------------------------------------------------------------
# Fake sensor on the bus
# --------------------------------------------------------------------------------------------
class Rig:
    """The driver on a bus whose far end is host.ms5837_model.MS5837Model (`fake`), at time `t`."""

    def __init__(self, drv, variant=V30, osr=4, prom=None, t0=0, step=50, seed=1):
        self.ffi, self.lib = drv
        self.prom = prom if prom is not None else make_prom(random.Random(seed),
                                                            PROM_30BA_EXAMPLE[1:7], 0x1A << 5)
        rng = random.Random(seed)
        # water between 1 and 2 bar at 12..18 degC, drawn anew for each conversion: D1 never sticks
        self.fake = MS5837Model("30BA" if variant == V30 else "02BA", now_us=lambda: self.t,
                                water=lambda: (rng.uniform(101_325, 200_000), rng.randrange(1200, 1800)),
                                prom=self.prom)
        self.handle = self.ffi.new_handle(self)
        self.bus = self.ffi.new("abc_bus_t *")
        self.bus.write = self.lib.fake_bus_write
        self.bus.read = self.lib.fake_bus_read
        self.bus.ctx = self.handle
        self.dev = self.ffi.new("ms5837_dev_t *")
        self.variant, self.osr = variant, osr
        self.t = t0
        self.polls = []            # (first, end) index into fake.log of each poll's transfers
        self.callback_errors = []  # exceptions raised inside the bus callbacks
        self.init_rc = self.lib.ms5837_init(self.dev, self.bus, variant, osr)
        self.step = step
        self.samples = []          # (t, result dict)
        self.errors = []           # (t, rc)

    def guarded(self, fn, *args):
        """fn(*args) from a C callback: an exception is kept (raised by poll()) and the bus sees EBUS."""
        try:
            return fn(*args)
        except Exception as e:                     # pragma: no cover - surfaced by poll()
            self.callback_errors.append(e)
            return None

    def per_poll(self):
        """The ops ("w"/"r") of each poll that touched the bus."""
        return [[op for _t, op, _v in self.fake.log[a:b]] for a, b in self.polls if b > a]

    def poll(self):
        first = len(self.fake.log)
        rc = self.lib.ms5837_poll(self.dev, self.t & 0xFFFFFFFF)
        self.polls.append((first, len(self.fake.log)))
        if self.callback_errors:
            raise self.callback_errors[0]
        if rc == self.lib.MS5837_SAMPLE:
            out = self.ffi.new("ms5837_result_t *")
            assert self.lib.ms5837_take_sample(self.dev, out)
            assert not self.lib.ms5837_take_sample(self.dev, out)
            self.samples.append((self.t, as_dict(out)))
        elif rc < 0:
            self.errors.append((self.t, rc))
        else:
            assert rc == self.lib.MS5837_OK
        self.t += self.step
        return rc

    def run_until(self, pred, max_us):
        end = self.t + max_us
        while self.t < end:
            rc = self.poll()
            if pred(rc):
                return rc
        raise AssertionError("condition not reached in %d us" % max_us)

    def run_samples(self, n, max_us=None):
        want = len(self.samples) + n
        max_us = max_us or 20000 + n * 3 * CONV_MAX_US[self.osr] + 200000
        self.run_until(lambda rc: len(self.samples) >= want, max_us)
        return self.samples[-n:]

    def err(self, code):
        return self.dev.err_count[-code]


def _check_samples_against_fake(rig, drv, samples):
    """Each sample is ms5837_compensate (and the Python reference) of the last D1, D2 handed out."""
    by_read_time = {}
    last = {}
    for kind, v, _t_cmd, t_read in rig.fake.returned:
        last[kind] = v
        if kind == "D2":
            by_read_time[t_read] = (last["D1"], v)
    for t, s in samples:
        d1, d2 = by_read_time[t]
        assert (s["d1"], s["d2"]) == (d1, d2)
        assert s == c_compensate(drv, rig.variant, rig.prom, d1, d2)
        assert s == ref_compensate(rig.variant, rig.prom, d1, d2)


OSR_CASES = [(V30, o) for o in range(5)] + [(V02, o) for o in range(6)]


@pytest.mark.parametrize("variant,osr", OSR_CASES,
                         ids=["%s-%d" % ("30BA" if v == V30 else "02BA", 256 << o)
                              for v, o in OSR_CASES])
def test_state_machine_sequence_and_timing(drv, variant, osr):
    ffi, lib = drv
    rng = random.Random(osr)
    prom = make_prom(rng, PROM_30BA_EXAMPLE[1:7] if variant == V30 else PROM_02BA_EXAMPLE[1:7],
                     (0x1A if variant == V30 else 0x15) << 5)
    rig = Rig(drv, variant, osr, prom=prom, step=50)
    assert rig.init_rc == lib.MS5837_OK
    assert rig.dev.stuck_limit == lib.MS5837_STUCK_LIMIT_DEFAULT == 50
    assert rig.dev.addr7 == lib.MS5837_I2C_ADDR == ADDR
    samples = rig.run_samples(4)
    fk = rig.fake
    assert not fk.violations and fk.early_reads == 0 and not rig.errors

    # Command sequence: reset, PROM words 0..6, then (D1, ADC read, D2, ADC read) repeating.
    writes = [c for (_t, op, c) in fk.log if op == "w"]
    d1c, d2c = 0x40 + 2 * osr, 0x50 + 2 * osr
    expect = [0x1E] + [0xA0 + 2 * k for k in range(7)]
    expect += [d1c, 0x00, d2c, 0x00] * 4
    assert writes[: len(expect)] == expect
    reads = [n for (_t, op, n) in fk.log if op == "r"]
    assert reads[:11] == [2] * 7 + [3] * 4

    # One sensor command per poll: a write, or a write followed by its read.
    per_poll = rig.per_poll()
    assert all(ops in (["w"], ["w", "r"]) for ops in per_poll), per_poll

    # Timing: reset wait, then every ADC read at the first poll >= max conversion + margin.
    t_reset = fk.log[0][0]
    t_prom0 = next(t for (t, op, c) in fk.log if op == "w" and c == 0xA0)
    assert lib.MS5837_RESET_WAIT_US == 10000
    assert 10000 <= t_prom0 - t_reset < 10000 + rig.step
    wait = CONV_MAX_US[osr] + lib.MS5837_CONV_MARGIN_US
    for _kind, _v, t_cmd, t_read in fk.returned:
        assert wait <= t_read - t_cmd < wait + rig.step
    # Sample period is at least the advertised cycle time, and not much more.
    ts = [t for t, _ in samples]
    for a, b in zip(ts, ts[1:]):
        assert lib.ms5837_cycle_time_us(osr) <= b - a <= lib.ms5837_cycle_time_us(osr) + 4 * rig.step

    _check_samples_against_fake(rig, drv, samples)
    assert rig.dev.sample_count == 4 and rig.dev.healthy
    assert list(rig.dev.prom)[:7] == prom[:7]
    assert lib.ms5837_error_count(rig.dev, lib.MS5837_OK) == 0


@pytest.mark.parametrize("t0_before_wrap", [5, 9000, 10030, 14000, 21000, 29000])
def test_time_wraparound(drv, t0_before_wrap):
    _, lib = drv
    rig = Rig(drv, V30, 4, t0=2**32 - t0_before_wrap, step=50)
    samples = rig.run_samples(3)
    assert not rig.fake.violations and rig.fake.early_reads == 0 and not rig.errors
    wait = CONV_MAX_US[4] + lib.MS5837_CONV_MARGIN_US
    for _k, _v, t_cmd, t_read in rig.fake.returned:
        assert wait <= t_read - t_cmd < wait + rig.step
    _check_samples_against_fake(rig, drv, samples)


def test_slow_polling_still_correct(drv):
    """Polling much slower than the conversion time only delays samples."""
    rig = Rig(drv, V02, 2, prom=make_prom(random.Random(3), PROM_02BA_EXAMPLE[1:7]), step=3333)
    samples = rig.run_samples(5)
    assert not rig.fake.violations and rig.fake.early_reads == 0 and not rig.errors
    _check_samples_against_fake(rig, drv, samples)


def test_init_rejects_bad_arguments(drv):
    ffi, lib = drv
    rig = Rig(drv, V30, 5)                  # OSR 8192 is not in the 30BA table
    assert rig.init_rc == lib.MS5837_ERR_PARAM
    for _ in range(5):
        assert rig.poll() == lib.MS5837_ERR_PARAM
    assert rig.fake.log == []               # a disabled device never touches the bus
    assert Rig(drv, V02, 5).init_rc == lib.MS5837_OK
    assert Rig(drv, 2, 3).init_rc == lib.MS5837_ERR_PARAM
    assert Rig(drv, V30, 6).init_rc == lib.MS5837_ERR_PARAM
    dev = ffi.new("ms5837_dev_t *")
    assert lib.ms5837_init(dev, ffi.NULL, V30, 4) == lib.MS5837_ERR_PARAM
    bus = ffi.new("abc_bus_t *")            # function pointers left NULL
    assert lib.ms5837_init(dev, bus, V30, 4) == lib.MS5837_ERR_PARAM
    assert lib.ms5837_init(ffi.NULL, bus, V30, 4) == lib.MS5837_ERR_PARAM
    assert lib.ms5837_poll(ffi.NULL, 0) == lib.MS5837_ERR_PARAM


def test_error_codes(drv):
    _, lib = drv
    errs = [lib.MS5837_ERR_NACK, lib.MS5837_ERR_TIMEOUT, lib.MS5837_ERR_BUS, lib.MS5837_ERR_CRC,
            lib.MS5837_ERR_ZERO_READING, lib.MS5837_ERR_ONES_READING, lib.MS5837_ERR_STUCK,
            lib.MS5837_ERR_PARAM]
    assert (lib.MS5837_SAMPLE, lib.MS5837_OK) == (1, 0)
    assert sorted(-e for e in errs) == list(range(1, lib.MS5837_ERR_KINDS))
    assert (lib.ABC_BUS_OK, lib.ABC_BUS_ENACK, lib.ABC_BUS_ETIMEOUT, lib.ABC_BUS_EBUS) == (0, -1, -2, -3)


# --- fault injection -------------------------------------------------------------------------
def _is_conv(base):
    return lambda cmd: cmd is not None and (cmd & 0xF0) == base


def _setup_fault(rig, kind):
    f = rig.fake
    if kind == "nack_write_reset":
        f.inject("write", -1, lambda c: c == 0x1E)
    elif kind == "nack_write_prom":
        f.inject("write", -1, lambda c: c == 0xA6)
    elif kind == "nack_write_conv_d1":
        f.inject("write", -1, _is_conv(0x40))
    elif kind == "nack_write_conv_d2":
        f.inject("write", -1, _is_conv(0x50))
    elif kind == "nack_write_adc_cmd":
        f.inject("write", -1, lambda c: c == 0x00)
    elif kind == "nack_read_prom":
        f.inject("read", -1, lambda c: c == 0xAC)
    elif kind == "nack_read_adc":
        f.inject("read", -1, lambda c: c == 0x00)
    elif kind == "timeout_write":
        f.inject("write", -2, _is_conv(0x50))
    elif kind == "timeout_read":
        f.inject("read", -2, lambda c: c == 0x00)
    elif kind == "ebus_read":
        f.inject("read", -3, lambda c: c == 0xA2)
    elif kind == "unknown_bus_code":
        f.inject("write", -42, lambda c: c == 0x00)
    elif kind == "positive_bus_code":
        f.inject("read", 1, lambda c: c == 0x00)
    elif kind == "zero_d1":
        f.d1_override = 0
    elif kind == "zero_d2":
        f.d2_override = 0
    elif kind == "ones_d1":
        f.d1_override = 0xFFFFFF
    elif kind == "ones_d2":
        f.d2_override = 0xFFFFFF
    elif kind == "slow_chip":
        f.conv_scale = 1.6
    elif kind == "bad_crc":
        f.prom_xor[3] = 0x0010
    elif kind == "bad_crc_nibble":
        f.prom_xor[0] = 0x1000
    elif kind == "prom_all_zero":
        f.prom_xor = [w for w in rig.prom]       # every word reads 0 (valid CRC of zeros!)
    elif kind == "absent":
        f.present = False
    else:
        raise KeyError(kind)


def _clear_fault(rig):
    rig.fake.clear_faults()


# kind -> (expected code name, injected during start-up (True) or steady state, persistent)
FAULTS = {
    "nack_write_reset": ("MS5837_ERR_NACK", True, False),
    "nack_write_prom": ("MS5837_ERR_NACK", True, False),
    "nack_write_conv_d1": ("MS5837_ERR_NACK", False, False),
    "nack_write_conv_d2": ("MS5837_ERR_NACK", False, False),
    "nack_write_adc_cmd": ("MS5837_ERR_NACK", False, False),
    "nack_read_prom": ("MS5837_ERR_NACK", True, False),
    "nack_read_adc": ("MS5837_ERR_NACK", False, False),
    "timeout_write": ("MS5837_ERR_TIMEOUT", False, False),
    "timeout_read": ("MS5837_ERR_TIMEOUT", False, False),
    "ebus_read": ("MS5837_ERR_BUS", True, False),
    "unknown_bus_code": ("MS5837_ERR_BUS", False, False),
    "positive_bus_code": ("MS5837_ERR_BUS", False, False),
    "zero_d1": ("MS5837_ERR_ZERO_READING", False, True),
    "zero_d2": ("MS5837_ERR_ZERO_READING", False, True),
    "ones_d1": ("MS5837_ERR_ONES_READING", False, True),
    "ones_d2": ("MS5837_ERR_ONES_READING", False, True),
    "slow_chip": ("MS5837_ERR_ZERO_READING", False, True),
    "bad_crc": ("MS5837_ERR_CRC", True, True),
    "bad_crc_nibble": ("MS5837_ERR_CRC", True, True),
    "prom_all_zero": ("MS5837_ERR_CRC", True, True),
    "absent": ("MS5837_ERR_NACK", True, True),
}


@pytest.mark.parametrize("kind", list(FAULTS))
def test_fault_is_reported_counted_and_recovered(drv, kind):
    _, lib = drv
    code_name, at_start, persistent = FAULTS[kind]
    code = getattr(lib, code_name)
    rig = Rig(drv, V30, 1, step=50)
    if not at_start:
        rig.run_samples(2)
    n_samples = len(rig.samples)
    _setup_fault(rig, kind)

    rc = rig.run_until(lambda r: r < 0, 200000)
    assert rc == code
    assert rig.err(code) == 1 and rig.dev.err_count[0] == 1
    assert lib.ms5837_error_count(rig.dev, code) == 1
    assert lib.ms5837_error_count(rig.dev, lib.MS5837_OK) == 1
    assert rig.dev.last_error == code
    assert not rig.dev.healthy
    assert rig.dev.state == lib.MS5837_ST_RESET
    assert len(rig.samples) == n_samples          # nothing published from a faulty cycle
    # recovery starts with a reset command on the very next poll
    n_log = len(rig.fake.log)
    rig.poll()
    assert rig.fake.log[n_log][1:] == ("w", 0x1E)

    if persistent:        # still broken: faults keep coming, each counted, no samples
        rig.run_until(lambda r: rig.err(code) >= 3, 300000)
        assert len(rig.samples) == n_samples and not rig.dev.healthy
        _clear_fault(rig)
    early = rig.fake.early_reads
    assert (early > 0) == (kind == "slow_chip")   # only the slow chip is ever read early
    n_err = rig.dev.err_count[0]
    first = rig.run_samples(1)                    # finishes the reset already under way
    assert rig.dev.err_count[0] == n_err          # no further faults once it is fixed
    resets = rig.dev.reset_count
    samples = first + rig.run_samples(3)
    assert rig.dev.err_count[0] == n_err
    assert rig.dev.reset_count == resets          # ... and no further resets
    assert rig.dev.healthy and rig.dev.last_error == code   # last_error keeps the history
    _check_samples_against_fake(rig, drv, samples)
    assert rig.fake.early_reads == early
    assert not rig.fake.violations
    # only the injected kind was counted
    for other in range(1, lib.MS5837_ERR_KINDS):
        if other != -code:
            assert rig.dev.err_count[other] == 0, other


def test_absent_device_counts_every_attempt(drv):
    _, lib = drv
    rig = Rig(drv, V30, 4, step=100)
    rig.fake.present = False
    for _ in range(20):
        assert rig.poll() == lib.MS5837_ERR_NACK
    assert rig.err(lib.MS5837_ERR_NACK) == 20 and rig.dev.reset_count == 20
    rig.fake.present = True
    _check_samples_against_fake(rig, drv, rig.run_samples(2))


@pytest.mark.parametrize("limit", [None, 3, 1])
def test_stuck_d1_detection(drv, limit):
    _, lib = drv
    rig = Rig(drv, V30, 0, step=50)
    if limit is not None:
        rig.dev.stuck_limit = limit
    n = rig.dev.stuck_limit
    assert n == (50 if limit is None else limit)
    if n > 1:
        rig.run_samples(2)
    before = len(rig.samples)
    rig.fake.d1_override = 4958000
    rc = rig.run_until(lambda r: r < 0, 5_000_000)
    assert rc == lib.MS5837_ERR_STUCK and rig.err(rc) == 1
    assert len(rig.samples) - before == n - 1       # the N-th identical reading is the fault
    d1s = [v for k, v, _a, _b in rig.fake.returned if k == "D1"]
    assert d1s[-n:] == [4958000] * n and (n == len(d1s) or d1s[-n - 1] != 4958000)
    # still stuck after the reset: the run is kept across resets, so the first identical reading
    # after the reset is a fault again and no stuck sample is published in between
    before, n_d1 = len(rig.samples), len(d1s)
    rig.run_until(lambda r: r < 0, 5_000_000)
    assert rig.err(lib.MS5837_ERR_STUCK) == 2
    assert len(rig.samples) - before == 0
    assert len([1 for k, *_ in rig.fake.returned if k == "D1"]) - n_d1 == 1
    rig.fake.d1_override = None
    if n > 1:
        _check_samples_against_fake(rig, drv, rig.run_samples(3))
        assert rig.dev.err_count[0] == 2


def test_stuck_detection_disabled_with_zero(drv):
    _, lib = drv
    rig = Rig(drv, V30, 0, step=50)
    rig.dev.stuck_limit = 0
    rig.fake.d1_override = 4958000
    rig.run_samples(120)
    assert rig.dev.err_count[0] == 0


def test_samples_after_recovery_use_new_prom(drv):
    """After a reset the PROM is read again: a different (valid) PROM is picked up."""
    _, lib = drv
    rig = Rig(drv, V30, 2, step=50)
    rig.run_samples(2)
    new_prom = make_prom(random.Random(77), [34000, 36000, 20000, 22000, 26600, 26000], 0x1A << 5)
    rig.fake.prom = new_prom
    rig.prom = new_prom
    rig.fake.inject("read", -1, lambda c: c == 0x00)
    rig.run_until(lambda r: r < 0, 100000)
    samples = rig.run_samples(2)
    assert list(rig.dev.prom)[:7] == new_prom[:7]
    _check_samples_against_fake(rig, drv, samples)
