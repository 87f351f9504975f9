"""Processor-in-the-loop: the generated controller and the MS5837 math built for the Cortex-M4
(the firmware's flags) and run on Unicorn, against the Python fixed twin and the host C.

Skipped, with the package to install, without arm-none-eabi-gcc, unicorn or pyelftools.
"""
import random
import shutil

import pytest

from codegen.profile import load_profile
from codegen.profile_cases import variant_profiles
from host import pil
from host.verify import verify

MISSING = pil.toolchain_missing()
needs_pil = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")

# Budget of the default profile's worst-case step (the brief's figures).
BUDGET_INSTRUCTIONS = 1500
BUDGET_MEDIAN = 1000
BUDGET_STACK = 512
# what `abcdepth verify --target arm --json` has always given, and what the one lockstep adds to it
LOCKSTEP_KEYS = {"target", "steps", "runs", "max_lsb_diff", "instructions_per_step", "stack_bytes", "cycles_per_step",
                 "cycles_per_step_flash"}
LOCKSTEP_KEYS_HOST = {"saturation_events", "signals", "input_clamps", "gain_changes", "gain_refusals"}


@pytest.fixture(scope="module")
def paper():
    return load_profile()


@pytest.fixture(scope="module")
def arm(paper):
    return pil.ArmController(paper)


@pytest.fixture(scope="module")
def default_lockstep(paper):
    return pil.verify_arm(paper, 3000, seed=1)


# --------------------------------------------------------------------------------------------
# Skip reasons (run without the toolchain too)
# --------------------------------------------------------------------------------------------
def test_missing_tools_are_named(monkeypatch):
    real_which = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name: None if name == pil.CC else real_which(name))
    reason = pil.toolchain_missing()
    assert pil.CC in reason and "gcc-arm-none-eabi" in reason   # arm-none-eabi-gcc, and the package
    monkeypatch.setattr(shutil, "which", lambda name: "/bin/true")
    import builtins

    real_import = builtins.__import__

    def no_unicorn(name, *a, **k):
        if name == "unicorn":
            raise ImportError(name)
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_unicorn)
    assert "unicorn" in pil.toolchain_missing()


# --------------------------------------------------------------------------------------------
# The image
# --------------------------------------------------------------------------------------------
@needs_pil
def test_image_keyed_and_float_free(paper):
    img = pil.build_image(paper)
    assert img.elf.exists() and img.elf.parent.name == img.key
    assert pil.build_image(paper).elf == img.elf                  # cached by key
    other = pil.build_image(variant_profiles()["woc"])
    assert other.key != img.key                                   # another profile, another ELF
    elf = pil.read_elf(img.elf)
    soft = [n for n in elf.symbols if n.startswith(("__aeabi_f", "__aeabi_d")) or pil.SOFT_FLOAT.match(n)]
    assert soft == []
    assert img.info["fpu_insns_controller"] == []
    assert img.info["cflags"][:4] == ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]
    for flag in ("-Os", "-std=c99", "-ffunction-sections", "-fdata-sections", "-Werror", "-ffp-contract=off"):
        assert flag in img.info["cflags"]
    assert elf.symbols["pil_vectors"][0] == pil.FLASH[0]          # the two-word table starts flash
    assert not any(n in elf.symbols for n in ("board_init", "abc_hal_init", "Reset_Handler"))


@needs_pil
def test_state_layout_matches_host_build(arm, paper):
    from host.cbuild import CController

    c = CController(paper)
    assert arm.state_size == c.ffi.sizeof("abc_state_t") == pil.read_elf(arm.image.elf).symbols["pil_state"][1]
    for name, word, _n in arm._plan:
        assert 4 * word == c.ffi.offsetof("abc_state_t", name), name


# --------------------------------------------------------------------------------------------
# Lockstep: Python fixed twin, host C, ARM C
# --------------------------------------------------------------------------------------------
@needs_pil
def test_lockstep_default_profile(default_lockstep):
    r = default_lockstep
    assert set(r) == LOCKSTEP_KEYS | LOCKSTEP_KEYS_HOST, r.get("mismatch")
    assert r["target"] == "arm" and r["steps"] == 3000 and r["max_lsb_diff"] == 0
    assert r["saturation_events"] == 0
    ips = r["instructions_per_step"]
    assert 0 < ips["min"] <= ips["median"] <= ips["max"]
    assert 0 < r["stack_bytes"] < 8192
    assert r["gain_changes"] >= 2   # the gains drawn at each run's start and under way, on all three columns


@needs_pil
def test_tunable_gains_on_the_target_agree_with_the_host_build(arm, paper):
    """abc_tunable_set/get on the Cortex-M4 (the float as its bits through pil_tunable_*_bits): the same
    acceptances, the same st->gains and values as the host build, for values in, at and beyond the box."""
    from host.cbuild import CController

    c = CController(paper)
    sa, sc = arm.init(), c.init()
    assert arm.to_fstate(sa) == c.to_fstate(sc)
    for i, t in enumerate(paper.tunable):
        for v in (t.lo, t.hi, 0.5 * (t.lo + t.hi), t.default, float("nan"), float("inf"), t.hi * 1.5, -t.lo):
            oa, sa = arm.tunable_set(sa, i, v)
            oc, sc = c.tunable_set(sc, i, v)
            assert oa == oc == (t.lo <= v <= t.hi), (t.param, v)
            assert arm.to_fstate(sa) == c.to_fstate(sc)
            assert arm.tunable_get(sa, i) == c.tunable_get(sc, i)
    assert not arm.tunable_set(sa, len(paper.tunable), 0.6)[0]
    assert arm.image.info["fpu_insns_controller"] == [] and set(arm.image.info["fpu_moves_tunable_api"]) <= \
        {"vmov", "vstr", "vldr"}


@needs_pil
@pytest.mark.parametrize("name", ["rules25", "woc"])
def test_lockstep_variants(name):
    r = verify(variant_profiles()[name], 1200, seed=3, runs=4, target="arm")   # what verify_arm runs
    assert r.mismatch is None, r.mismatch
    assert r.max_lsb_diff == 0 and r.steps == 1200 and r.saturation_events == 0
    assert 0 < r.instructions_per_step["min"] <= r.instructions_per_step["max"] and r.stack_bytes > 0


def test_verify_refuses_an_unknown_target(paper):
    with pytest.raises(ValueError, match="target"):
        verify(paper, 10, target="riscv")


@needs_pil
def test_wrong_readback_is_caught(paper, monkeypatch):
    """One bit of u flipped in what is read back from the target, at the 40th step."""
    real = pil.ArmController.to_fstate
    calls = {"n": 0}

    def bad(self, st):
        s = real(self, st)
        calls["n"] += 1
        return type(s)(**{**s.as_dict(), "u": s.u ^ 1}) if calls["n"] == 40 else s

    monkeypatch.setattr(pil.ArmController, "to_fstate", bad)
    r = pil.verify_arm(paper, 200, seed=2, runs=2)
    m = r["mismatch"]
    assert m["signal"] == "u" and m["step"] == 39 and r["steps"] == 40
    v = m["values"]
    assert v["python_fixed"] == v["c_host"] and v["c_arm"] == v["c_host"] ^ 1
    assert r["max_lsb_diff"] == 1 and len(m["inputs"]) == 5


@needs_pil
def test_corrupted_input_to_one_side_is_caught(paper, monkeypatch):
    """The ARM column alone gets a depth 1 µm off at its 25th step (closed loop: never clamped)."""
    real = pil.ArmController.step
    calls = {"n": 0}

    def bad(self, st, z_um, zd_um):
        calls["n"] += 1
        return real(self, st, z_um + 1 if calls["n"] == 25 else z_um, zd_um)

    monkeypatch.setattr(pil.ArmController, "step", bad)
    r = pil.verify_arm(paper, 200, seed=2, runs=2)
    m = r["mismatch"]
    assert m["run"] == "closed-loop#0" and m["step"] == 24
    assert m["signal"] == "z"                          # the first field in state order that moves
    v = m["values"]
    assert v["python_fixed"] == v["c_host"] != v["c_arm"]


# --------------------------------------------------------------------------------------------
# Counting and stack
# --------------------------------------------------------------------------------------------
@needs_pil
def test_block_counts_match_per_instruction_hook(arm):
    """Blocks decoded once count what UC_HOOK_CODE reports plus the IT-conditional instructions whose
    condition failed (issued as no-ops, not reported by the hook); every such one is checked to be in
    an IT block. The native (C) and Python block hooks agree, and the state is the same in all modes."""
    st = arm.init()
    inputs = [(500_000, 650_000), (520_000, 650_000), (0, 10_000_000), (2**31 - 1, -2**31), (3_000_000, 650_000)]
    m = arm.m
    skipped_total = 0
    for z, zd in inputs:
        before = st.raw
        results = {}
        for mode in ("native", "python", "code"):
            m.write(arm.state_addr, before)
            m.call(arm.api["step"], arm.state_addr, z, zd, count=mode)
            results[mode] = (m.last_instructions, m.read(arm.state_addr, arm.state_size))
        n_code, skipped = m.last_code_count, m.last_it_skipped
        assert results["native"] == results["python"] == results["code"]
        assert results["native"][0] == n_code + skipped
        skipped_total += skipped
        st.raw = results["native"][1]
    # ms5837_crc4 (a loop with IT blocks) on the same footing
    pil.ArmMS5837(m)._prom([0x0A1C, 34982, 36352, 20328, 22354, 26646, 26146, 0])
    m.call(arm.api["ms_crc4"], arm.api["prom"], count="code")
    n_block_code = m.last_instructions
    m.call(arm.api["ms_crc4"], arm.api["prom"], count="native")
    assert m.last_instructions == n_block_code == m.last_code_count + m.last_it_skipped
    assert skipped_total > 0          # the controller does have IT blocks whose condition fails


def test_thumb_decoding():
    # 16-bit: movs r0, #1 (2001); 32-bit: bl (f000 f800), ldr.w (f8d0 0000), mov.w (f04f 0000); it eq (bf08)
    code = bytes.fromhex("0120" "00f000f8" "d0f80000" "4ff00000" "08bf" "0120")
    assert pil.thumb_insn_count(code) == 6
    assert pil.it_shadow(code, 0) == {16}
    assert pil.it_shadow(bytes.fromhex("0cbf" "0120" "0020" "0120"), 0x100) == {0x102, 0x104}   # ite eq


@needs_pil
def test_stack_high_water(arm):
    """Painted high-water mark: positive, inside the painted region, and equal to the lowest stack
    address a memory-write hook sees."""
    import unicorn

    m = arm.m
    m.paint_stack()
    lowest = [m.estack]

    def on_write(_uc, _access, address, _size, _value, _user):
        if m.stack_start <= address < m.estack:
            lowest[0] = min(lowest[0], address)

    h = m.uc.hook_add(unicorn.UC_HOOK_MEM_WRITE, on_write)
    try:
        st = arm.init()
        for i in range(200):
            arm.step(st, 400_000 + 7_919 * (i % 37), 650_000 if i < 100 else 2_000_000)
    finally:
        m.uc.hook_del(h)
    used = arm.stack_bytes
    assert 0 < used < m.stack_size
    assert used == m.estack - (lowest[0] & ~3)


@needs_pil
def test_default_profile_stack_budget(default_lockstep):
    assert default_lockstep["stack_bytes"] <= BUDGET_STACK


@needs_pil
def test_default_profile_instruction_budget(default_lockstep):
    """Issue 15's targets for the paper profile's fixed-point step: worst case <= 1,500
    instructions, median <= 1,000 (docs/pil.md has the measured table)."""
    counts = default_lockstep["instructions_per_step"]
    assert counts["max"] <= BUDGET_INSTRUCTIONS and counts["median"] <= BUDGET_MEDIAN, counts


@needs_pil
@pytest.mark.parametrize("name, budget", [("rules25", 3000), ("robust", BUDGET_INSTRUCTIONS),
                                          ("pid", BUDGET_INSTRUCTIONS)])
def test_other_profiles_instruction_budget(name, budget):
    """The 25-rule profile within 3,000 instructions worst case, robust and the PID within 1,500
    (a shorter lockstep, 0 LSB on the way)."""
    variants = variant_profiles()
    p = variants[name] if name in variants else load_profile(name)
    r = pil.verify_arm(p, 1000, seed=2)
    assert r["max_lsb_diff"] == 0 and r["instructions_per_step"]["max"] <= budget, r["instructions_per_step"]


@needs_pil
def test_batch_matches_steps(arm, paper):
    from host.cbuild import CController

    rng = random.Random(5)
    z = [rng.randint(-1_000_000, 11_000_000) for _ in range(600)]
    zd = [rng.randint(0, 10_000_000) for _ in range(600)]
    c = CController(paper)
    sc = c.init()
    host_pwm = c.batch(sc, z, zd)
    sa = arm.init()
    arm_pwm = arm.batch(sa, z, zd)                   # 600 > the image's 256-sample buffers: 3 chunks
    assert arm_pwm == host_pwm
    assert arm.to_fstate(sa) == c.to_fstate(sc)
    s1 = arm.init()
    for a, b in zip(z, zd):
        arm.step(s1, a, b)
    assert s1.raw == sa.raw


# --------------------------------------------------------------------------------------------
# MS5837 driver math: ARM build against the host build
# --------------------------------------------------------------------------------------------
HOST_FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-fsanitize=undefined", "-fno-sanitize-recover",
              "-fno-wrapv"]


@pytest.fixture(scope="module")
def host_ms():
    """The driver built for the host (as tests/firmware/test_ms5837.py does, with UBSan; host.cbuild.build_c)."""
    from host.cbuild import build_c

    mod = build_c("ms5837_pil_host", [pil.APP_DIR / "abc_bus.h", pil.APP_DIR / "ms5837.h"], [pil.APP_DIR / "ms5837.c"],
                  HOST_FLAGS, link_flags=["-fsanitize=undefined"])
    return mod.ffi, mod.lib


def host_result(host_ms, first_order, v, prom, d1, d2):
    ffi, lib = host_ms
    out = ffi.new("ms5837_result_t *")
    (lib.ms5837_compensate_first_order if first_order else lib.ms5837_compensate)(
        v, ffi.new("uint16_t[8]", prom), d1, d2, out)
    return {name: getattr(out, name) for name, _c in pil.MS5837_RESULT_FIELDS}


@pytest.fixture(scope="module")
def arm_ms(arm):
    return pil.ArmMS5837(arm.m)


@needs_pil
def test_ms5837_layout(arm_ms, host_ms):
    ffi, _lib = host_ms
    assert arm_ms.result_size == ffi.sizeof("ms5837_result_t") == 72
    for (name, _c), off in zip(pil.MS5837_RESULT_FIELDS, arm_ms._offsets):
        assert off == ffi.offsetof("ms5837_result_t", name), name


@needs_pil
def test_ms5837_datasheet_examples_on_arm(arm_ms, host_ms):
    c30 = [0, 34982, 36352, 20328, 22354, 26646, 26146, 0]
    r = arm_ms.compensate_first_order(0, c30, 4958179, 6815414)
    assert (r["dt"], r["temp1"], r["sens1"], r["off1"], r["p1_raw"]) == (-5962, 1981, 1145816755, 2381323464, 39998)
    assert r == host_result(host_ms, True, 0, c30, 4958179, 6815414)
    assert arm_ms.compensate(0, c30, 4958179, 6815414) == host_result(host_ms, False, 0, c30, 4958179, 6815414)
    c02 = [0, 46372, 43981, 29059, 27842, 31553, 28165, 0]
    r = arm_ms.compensate_first_order(1, c02, 6465444, 8077636)
    assert (r["dt"], r["temp1"], r["off1"], r["sens1"], r["p1_raw"]) == (68, 2000, 5764707214, 3039050829, 110002)
    assert r == host_result(host_ms, True, 1, c02, 6465444, 8077636)
    assert pil.ms5837_arm("compensate", 1, c02, 6465444, 8077636) == host_result(host_ms, False, 1, c02, 6465444,
                                                                                 8077636)
    ffi, lib = host_ms
    for prom in (c30, c02):
        assert arm_ms.crc4(prom) == lib.ms5837_crc4(ffi.new("uint16_t[8]", prom))


@needs_pil
def test_ms5837_random_raw_values_match_host(arm_ms, host_ms):
    ffi, lib = host_ms
    rng = random.Random(11)
    edges = [0, 1, 0xFFFFFF, 0x1000000, 0xFFFFFFFF]
    for i in range(1500):
        v = rng.choice([0, 1, 0, 1, 2]) if i % 50 else 7          # 2 and 7: unknown variant (all-zero)
        prom = [rng.randrange(1 << 16) for _ in range(8)]
        if i % 97 == 0:
            prom = [rng.choice([0, 0xFFFF])] * 8
        d1 = rng.choice(edges) if i % 13 == 0 else rng.randrange(1 << 24)
        d2 = rng.choice(edges) if i % 17 == 0 else rng.randrange(1 << 24)
        assert arm_ms.compensate(v, prom, d1, d2) == host_result(host_ms, False, v, prom, d1, d2), (v, prom, d1, d2)
        assert arm_ms.compensate_first_order(v, prom, d1, d2) == host_result(host_ms, True, v, prom, d1, d2)
        assert arm_ms.crc4(prom) == lib.ms5837_crc4(ffi.new("uint16_t[8]", prom))
    for _ in range(1500):
        p = rng.choice([rng.randrange(-2**31, 2**31), rng.randrange(0, 400_000)])
        s = rng.choice([101_300, 101_325, rng.randrange(-2**31, 2**31)])
        rho = rng.choice([0, 997, 1029, 1, 0xFFFF, rng.randrange(1 << 16)])
        assert arm_ms.depth_um(p, s, rho) == lib.ms5837_depth_um(p, s, rho), (p, s, rho)
    assert arm_ms.depth_um(101_300, 101_300, 0) == -2**31


@needs_pil
@pytest.mark.parametrize("name, unit_fpu", [("f32", True), ("pid", False)])
def test_lockstep_other_variants_on_the_emulated_core(name, unit_fpu):
    """The float32 ABC (FPU on, as the startup enables it) and the PID run on the Cortex-M4 too:
    0 ulp / 0 LSB against their twins and the host C; the float32 one uses the FPU and no double."""
    prof = load_profile().with_changes(numeric="f32") if name == "f32" else load_profile("pid")
    r = verify(prof, 1500, seed=5, runs=3, target="arm")
    assert r.mismatch is None, r.mismatch
    assert r.max_lsb_diff == 0 and r.steps == 1500
    img = pil.build_image(prof)
    fpu = img.info["fpu_insns_controller"]
    assert bool(fpu) == unit_fpu and not [i for i in fpu if i.endswith(".f64")]
    fixed = verify(load_profile(), 300, seed=5, runs=1, target="arm").instructions_per_step["median"]
    assert 0 < r.instructions_per_step["median"] < fixed   # both are leaner than the fixed-point ABC


@needs_pil
def test_cycle_estimate_native_hook_equals_the_python_model(arm):
    """The native hook's cycle estimate equals host/pil/cycles.py's model recomputed from the block
    trace; cycles exceed instructions (loads, multi-register moves, taken branches cost more)."""
    from host.pil.cycles import cycle_tables, estimate_from_blocks
    from host.pil.emulator import FLASH, RETURN

    m = arm.m
    cyc, brk = cycle_tables(m.elf.path, FLASH[0], len(m.flash_image))
    st = arm.init()
    for z, zd in [(500_000, 650_000), (520_000, 650_000), (0, 10_000_000), (3_000_000, 650_000)]:
        before = st.raw
        m.write(arm.state_addr, before)
        m.call(arm.api["step"], arm.state_addr, z, zd, count="native")
        native = m.last_cycles
        m.write(arm.state_addr, before)
        m.call(arm.api["step"], arm.state_addr, z, zd, count="code")
        want, taken = estimate_from_blocks(m.last_trace, cyc, brk, FLASH[0], m.flash_image, RETURN)
        assert native == want and taken > 0
        assert native > m.last_instructions
        st.raw = m.read(arm.state_addr, arm.state_size)


def test_cycle_classes_follow_the_m4_table():
    from host.pil.cycles import classify

    assert classify("adds", "r0, r1, r2") == (1, False)
    assert classify("umull", "r0, r1, r2, r3") == (1, False)
    assert classify("ldr", "r0, [r1, #4]") == (2, False)
    assert classify("push", "{r4, r5, r6, lr}") == (5, False)
    assert classify("pop", "{r4-r7, pc}") == (6, True)
    assert classify("bne.n", "8000100 <x+0x10>") == (1, True)
    assert classify("bx", "lr") == (1, True)
    assert classify("sdiv", "r0, r1, r2") == (12, False)
    assert classify("vdiv.f32", "s0, s1, s2") == (14, False)
    assert classify("vldmia", "r0!, {s16-s19}") == (5, False)
