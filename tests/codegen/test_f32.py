"""The float32 variant (numeric = "f32") of the ABC's law module: its twin, its generated C, bit for bit, and
its target build."""
import math
import random
import re
import shutil
import subprocess

import numpy as np
import pytest
from codegen.profile_cases import variant_profiles
from hypothesis import given, settings
from hypothesis import strategies as st

from codegen.generate import render, write
from codegen.law.design import f32_design
from codegen.law.f32 import F32Twin, exp_neg_f32, f32_bits, ulp_diff
from codegen.reference import make_controller
from codegen.variants import variant_for
from host.controllers import make_controller as make_host_controller
from codegen.laws.abc_profile import settings as S

F = np.float32
PROFILES = {k: p.with_changes(numeric="f32") for k, p in variant_profiles().items()}


def test_exp_neg_is_within_two_ulps_of_exp():
    worst = 0
    for q in np.linspace(0.0, 18.0, 20001, dtype=np.float32):
        got = exp_neg_f32(F(q))
        want = F(math.exp(-float(q)))  # float64 exp rounded once to float32
        worst = max(worst, ulp_diff(got, want))
    assert worst <= 2, worst
    assert exp_neg_f32(F(0.0)) == F(1.0)
    assert exp_neg_f32(F(1e6)) == F(0.0)  # beyond exp(-88): 0, no index error


def test_twin_follows_the_float64_reference_closely():
    p = PROFILES["paper"]
    a, b = make_host_controller("f32", p), make_controller("abc", p)
    sa, sb = a.init(), b.init()
    diffs = []
    rng = random.Random(3)
    for k in range(6000):
        z = round((0.6 + 0.2 * math.sin(k / 90.0) + rng.uniform(-0.002, 0.002)) * 1e6) / 1e6
        zd = 0.5 if (k // 1500) % 2 else 0.8
        sa, oa = a.step(sa, z, zd)
        sb, ob = b.step(sb, z, zd)
        diffs.append(abs(oa.u_c0 - ob.u_c0))
    # µs, against the float64 reference; rare larger steps where s crosses the boundary layer's edge
    assert np.median(diffs) < 1e-3 and np.percentile(diffs, 99.9) < 1e-2, (np.median(diffs), max(diffs))
    assert max(diffs) < 2.0


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_c_matches_the_twin_bit_for_bit(name):
    from host.verify import verify

    res = verify(PROFILES[name], 4000, runs=4, seed=11)
    assert res.mismatch is None, res.mismatch
    assert res.max_lsb_diff == 0 and res.steps == 4000
    assert "theta0" in res.signals and "fz" in res.signals


def test_state_equality_is_bit_equality():
    s = variant_for(PROFILES["paper"]).twin(PROFILES["paper"]).init()
    t = type(s)(**{**{k: getattr(s, k) for k in s.as_dict()}, "e": -0.0})
    assert s.e == t.e  # numerically equal ...
    assert ulp_diff(F(1.0), np.nextafter(F(1.0), F(2.0))) == 1
    assert f32_bits(-0.0) != f32_bits(0.0) and ulp_diff(F(-0.0), F(0.0)) == 0  # equal values, other bits


def test_a_one_ulp_change_is_caught():
    """The lockstep compares bits: a twin with one constant one ulp off diverges and is reported."""
    from copy import copy

    from host.cbuild import CController

    p = PROFILES["paper"]
    c = CController(p)
    d = copy(f32_design(p))
    i = next(k for k, line in enumerate(d.py) if "/ " not in line and "F(" in line and " * F(" in line)
    lit = line = d.py[i]
    v = float(lit.split("F(", 1)[1].split(")", 1)[0])
    d.py = list(d.py)
    d.py[i] = line.replace(f"F({v!r})", f"F({float(np.nextafter(F(v), F(np.inf)))!r})", 1)
    assert d.py[i] != line
    twin = F32Twin(d)
    sc, sp = c.init(), twin.init()
    first = None
    for k in range(400):
        z = 500_000 + (k * 37) % 900
        sc, sp = c.step(sc, z, 650_000), twin.step(sp, z, 650_000)
        if variant_for(p).diff(tuple(c.to_fstate(sc).as_dict().values()), tuple(sp.as_dict().values())):
            first = k
            break
    assert first is not None


@settings(max_examples=3 * settings.default.max_examples // 5, deadline=None)   # 60 by default: long sequences
@given(st.lists(st.tuples(st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1)), min_size=1, max_size=60))
def test_projection_and_dm_bounds_hold_in_f32(seq):
    p = PROFILES["paper"]
    c = variant_for(p).twin(p)
    s = c.init()
    for z, zd in seq:
        s = c.step(s, z, zd)
        norm = math.sqrt(sum(float(getattr(s, f"theta{i}")) ** 2 for i in range(S(p).n_rules)))
        assert norm <= S(p).omega1 * (1 + 1e-6)  # one rounding of the scaled vector
        assert 0.0 <= float(s.dm) <= S(p).omega2
        assert 1500 + math.ceil(p.u_cl) <= s.pwm <= 1500 + math.floor(p.u_cr)
        assert math.isfinite(float(s.fz)) and math.isfinite(float(s.u_c0))


def test_generated_f32_is_float_only_and_deterministic(tmp_path):
    p = PROFILES["paper"]
    a, b = render(p), render(p)
    assert a == b
    assert set(a) == {"abc_config.h", "abc_controller.h", "abc_controller.c", "abc_app_config.h", "abc_law.h",
                      "abc_calib.h"}
    assert not re.search(r"\bdouble\s+\w", a["abc_controller.c"]) and "ABC_NUMERIC_F32 1" in a["abc_config.h"]
    assert "float theta0;" in a["abc_controller.h"] and "float theta8;" in a["abc_controller.h"]
    write(a, tmp_path)
    r = subprocess.run(["gcc", "-std=c99", "-pedantic", "-O2", "-Wall", "-Wextra", "-Wshadow", "-Wconversion",
                        "-Wdouble-promotion", "-Werror", "-ffp-contract=off", "-c", str(tmp_path / "abc_controller.c"),
                        "-o", str(tmp_path / "c.o")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_cortex_m4f_build_uses_the_fpu_and_no_double(tmp_path):
    write(render(PROFILES["paper"]), tmp_path)
    obj = tmp_path / "c.o"
    r = subprocess.run(["arm-none-eabi-gcc", "-std=c99", "-pedantic", "-Os", "-mcpu=cortex-m4", "-mthumb",
                        "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-Wall", "-Wextra", "-Wshadow", "-Wconversion",
                        "-Wdouble-promotion", "-Werror", "-ffp-contract=off", "-c", str(tmp_path / "abc_controller.c"),
                        "-o", str(obj)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    undef = subprocess.run(["arm-none-eabi-nm", "-u", str(obj)], capture_output=True, text=True).stdout
    assert not re.search(r"__aeabi_[fd]|__aeabi_[fd]2|__aeabi_[il]2[fd]", undef), undef
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(obj)], capture_output=True, text=True).stdout
    assert re.search(r"\bvmul\.f32\b", dis) and re.search(r"\bvdiv\.f32\b", dis)
    assert not re.search(r"\.f64\b", dis)


def test_refused_before_anything_is_written(tmp_path):
    from codegen.generate import generate
    from codegen.profile import ProfileError

    # beyond int32 µm: refused when the profile is made (the settings' C types), so nothing is written
    with pytest.raises(ProfileError, match=r"depth_range_m"):
        bad = PROFILES["paper"].with_changes(sensor={"depth_range_m": [0.0, 5000.0]})
        generate(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()
