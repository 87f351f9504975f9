"""Tunable gains (docs/model.md, "Tunable gains"): the profile's [tunable], abc_tunable_set/get in the
generated C and their twins, the derived constants bit for bit, refusals, and the range analysis at
the corners of the box."""
import itertools
import math
import random
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from codegen.fixedpoint import f32_bits_of, f32_value
from codegen.profile import ProfileError, load_profile
from codegen.variants import variant_for
from host.cbuild import CController
from codegen.laws.abc_profile import settings as S

NAMES = ("paper", "pid", "robust", "paper-f32")


def _profile(name):
    if name == "paper-f32":
        return load_profile("paper").with_changes(numeric="f32")
    return load_profile(name)


@pytest.fixture(scope="module")
def impls():
    """{name: (profile, C build, twin)}."""
    out = {}
    for n in NAMES:
        p = _profile(n)
        c = CController(p)
        out[n] = (p, c, variant_for(p).twin(p, c.d))
    return out


# ---- the profile -------------------------------------------------------------------------------
@pytest.mark.parametrize("tunable, match", [
    ({"lambda": [0.3, 1.2], "beta": [0, 1]}, r"unknown key \[tunable\] beta; known keys here: lambda, gamma"),
    ({"lambda": [1.2, 0.3]}, r"\[tunable\] lambda = \[1.2, 0.3\] has lo > hi; write it as \[0.3, 1.2\]"),
    ({"lambda": [0.7, 1.2]}, r"\[tunable\] lambda = \[0.7, 1.2\] does not hold the profile's value \[gains\] lambda = "
                             r"0.6; widen the range"),
    ({"gamma": [0.0, 0.02]}, r"\[tunable\] gamma low end must be > 0 \(got 0\): the law needs gamma positive"),
    ({"epsilon": [-0.1, 0.2]}, r"\[tunable\] epsilon low end must be > 0"),
    ({"kp": [-1.0, 900.0]}, r"\[tunable\] kp low end must be >= 0 \(got -1\)"),
    ({"kappa": 0.1}, r"\[tunable\] kappa must be a list of two finite numbers \[lo, hi\]"),
    ({"kappa": [0.05, float("inf")]}, r"\[tunable\] kappa must be a list of two finite numbers"),
    ({"leakage_per_s": [0.0, 1.5]}, r"\[tunable\] leakage_per_s high end must be below 1/s"),
])
def test_a_bad_tunable_box_is_refused_naming_the_field(tunable, match):
    raw = load_profile("robust" if "leakage_per_s" in tunable else "paper").raw
    raw = {k: v for k, v in raw.items() if k != "tunable"}
    from codegen.profile import profile_from_dict

    with pytest.raises(ProfileError, match=match):
        profile_from_dict({**raw, "tunable": tunable}, src="x.toml")


def test_a_bad_box_on_the_command_line_is_one_line_and_exit_2(tmp_path):
    import subprocess
    import sys

    text = (load_profile("paper").source and
            open(__import__("codegen.profile", fromlist=["PROFILE_DIR"]).PROFILE_DIR / "paper.toml").read())
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("lambda = [0.3, 1.2]", "lambda = [0.7, 1.2]"))
    r = subprocess.run([sys.executable, "-m", "host.cli", "generate", "--profile", str(bad), "--out",
                        str(tmp_path / "gen")], capture_output=True, text=True)
    assert r.returncode == 2 and not (tmp_path / "gen").exists()
    assert r.stderr.strip().count("\n") == 0 and "[tunable] lambda" in r.stderr and "widen the range" in r.stderr


def test_bundled_boxes_hold_their_values_and_the_law_picks_its_own():
    for n in ("paper", "paper50", "pid", "robust"):
        p = load_profile(n)
        assert p.tunable, n
        for t in p.tunable:
            assert t.lo < t.default < t.hi and t.default == p.gain_value(t.key)
    paper = load_profile("paper")
    assert [t.param for t in paper.tunable] == ["ABC_LAMBDA", "ABC_GAMMA", "ABC_KAPPA", "ABC_EPSILON"]
    assert (paper.tunable[0].lo, paper.tunable[0].hi) == (0.3, 1.2)
    assert [t.param for t in load_profile("pid").tunable] == ["PID_KP", "PID_KI", "PID_KD"]
    assert [t.key for t in load_profile("robust").tunable][-2:] == ["trim_gamma", "leakage_per_s"]
    # a profile without [tunable]: the law's own boxes (a factor 2 each way of the profile's value), and
    # the same profile as another law takes that law's tunables only
    from codegen.profile import profile_from_dict

    bare = profile_from_dict({k: v for k, v in paper.raw.items() if k != "tunable"})
    assert [(t.key, t.lo, t.hi) for t in bare.tunable] == [(k, 0.5 * v, 2.0 * v) for k, v in
                                                          (("lambda", 0.6), ("gamma", 0.01), ("kappa", 0.1),
                                                           ("epsilon", 0.1))]
    assert [t.param for t in load_profile("pid").with_changes(controller="abc").tunable] == \
        ["ABC_LAMBDA", "ABC_GAMMA", "ABC_KAPPA", "ABC_EPSILON"]


# ---- the C API against its twin ----------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_the_table_and_the_defaults_after_init(impls, name):
    p, c, twin = impls[name]
    sc, sp = c.init(), twin.init()
    assert c.to_fstate(sc) == sp
    for i, t in enumerate(p.tunable):
        e = c.lib.abc_tunables[i]
        assert c.ffi.string(e.name).decode() == t.param
        assert (e.lo, e.hi, e.dflt) == tuple(f32_value(f32_bits_of(x)) for x in (t.lo, t.hi, t.default))
        assert c.tunable_get(sc, i) == twin.tunable_get(sp, i) == f32_value(f32_bits_of(t.default))
    assert math.isnan(c.tunable_get(sc, len(p.tunable))) and math.isnan(twin.tunable_get(sp, len(p.tunable)))


def _values(p):
    """Floats around and inside the boxes, NaN, infinities, and extremes of float32."""
    edges = [x for t in p.tunable for x in (t.lo, t.hi)]
    near = st.sampled_from(edges).flatmap(lambda x: st.floats(x * 0.999 - 1e-9, x * 1.001 + 1e-9))
    return st.one_of(near, st.floats(allow_nan=True, allow_infinity=True), st.floats(-2.0, 2000.0),
                     st.sampled_from([0.0, -0.0, 1e-45, 3.4e38, 1e39]))


@pytest.mark.parametrize("name", NAMES)
def test_c_and_twin_agree_on_every_set_and_every_derived_constant(impls, name):
    """Many random values through abc_tunable_set: the C and the twin accept and refuse alike, and the
    whole st->gains (the float32 bits and every constant the setter derives) is bit for bit equal."""
    p, c, twin = impls[name]
    state = {"c": c.init(), "t": twin.init()}

    # 400 by default: every gain's box edges and beyond, many times over
    @settings(max_examples=4 * settings.default.max_examples, deadline=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(idx=st.integers(0, len(p.tunable)), value=_values(p))
    def check(idx, value):
        ok_c, state["c"] = c.tunable_set(state["c"], idx, value)
        ok_t, state["t"] = twin.tunable_set(state["t"], idx, value)
        assert ok_c == ok_t
        t = p.tunable[idx] if idx < len(p.tunable) else None
        v32 = f32_value(f32_bits_of(value))
        assert ok_c == (t is not None and math.isfinite(v32) and f32_value(f32_bits_of(t.lo)) <= v32
                        <= f32_value(f32_bits_of(t.hi)))
        assert c.to_fstate(state["c"]).gains == state["t"].gains
        if ok_c:
            assert c.tunable_get(state["c"], idx) == twin.tunable_get(state["t"], idx) == (0.0 if v32 == 0 else v32)

    check()


@pytest.mark.parametrize("name", NAMES)
def test_outside_the_box_nan_and_inf_are_refused_and_change_nothing(impls, name):
    p, c, twin = impls[name]
    sc, sp = c.init(), twin.init()
    for k in range(30):
        sc, sp = c.step(sc, 800_000 + 1000 * k, 900_000), twin.step(sp, 800_000 + 1000 * k, 900_000)
    before_c, before_t = bytes(c.ffi.buffer(sc)), sp
    for i, t in enumerate(p.tunable):
        w = t.hi - t.lo
        for bad in (float("nan"), float("inf"), -float("inf"), t.hi + 0.01 * w + 1e-6, t.lo - 0.01 * w - 1e-6,
                    t.hi * 2 + 1, -t.hi - 1, struct.unpack("<f", struct.pack("<I", 0x7FA00001))[0]):
            assert c.lib.abc_tunable_set(sc, i, bad) == -1, (t.param, bad)
            ok, sp = twin.tunable_set(sp, i, bad)
            assert not ok
    assert c.lib.abc_tunable_set(sc, len(p.tunable), p.tunable[0].default) == -1
    assert c.lib.abc_tunable_set(sc, 2**32 - 1, p.tunable[0].default) == -1
    assert bytes(c.ffi.buffer(sc)) == before_c and sp == before_t


@pytest.mark.parametrize("name", NAMES)
def test_a_set_applies_from_the_next_step_and_init_restores_the_defaults(impls, name):
    p, c, twin = impls[name]
    a, b = c.init(), c.init()
    for k in range(40):
        a, b = c.step(a, 700_000 + 2000 * k, 1_000_000), c.step(b, 700_000 + 2000 * k, 1_000_000)
    t = p.tunable[0]
    ok, b = c.tunable_set(b, 0, t.hi)
    sig = lambda st_: {k: v for k, v in c.to_fstate(st_).as_dict().items() if k != "gains"}  # noqa: E731
    assert ok and sig(a) == sig(b)                                # only the gains changed, nothing else yet
    a, b = c.step(a, 800_000, 1_000_000), c.step(b, 800_000, 1_000_000)
    term = "p_term" if p.law == "pid" else "s"
    assert sig(a)[term] != sig(b)[term]                           # the next step uses the new gain
    c.lib.abc_init(b)
    assert c.tunable_get(b, 0) == f32_value(f32_bits_of(t.default)) and c.to_fstate(b) == twin.init()


# ---- the range analysis covers the box ---------------------------------------------------------
@pytest.mark.parametrize("name", ("paper", "pid", "robust"))
def test_every_corner_of_the_box_runs_without_saturation_inside_the_analysed_ranges(impls, name):
    """The generated C at each corner of the [tunable] box (every gain at lo or hi), on closed-loop and
    adversarial inputs: no saturation event, and the state signals inside the design's ranges."""
    from host.verify import adversarial_inputs, closed_loop_inputs

    p, c, _ = impls[name]
    d = c.d
    checks = ({"u": "u", "theta0": "theta0", "dm": "dm", "s": "s"} if name != "pid"
              else {"u": "u", "integral": "integral"})

    def sig(k):
        """(lo, hi, frac) of a signal: the hand design's table, or a law module's analysed node."""
        if hasattr(d, "signals"):
            return d.signals[k].lo, d.signals[k].hi, d.signals[k].frac
        nid = d.g.law.decls[k].node.id
        return (*d.ranges[nid], d.frac[nid])

    corners = list(itertools.product(*[(t.lo, t.hi) for t in p.tunable]))
    rng = random.Random(7)
    worst = {k: 0.0 for k in checks}
    for corner in corners:
        st_ = c.init()
        for i, v in enumerate(corner):
            ok, st_ = c.tunable_set(st_, i, v)
            assert ok
        gen = closed_loop_inputs(p, rng, 500)
        zin = next(gen)
        try:
            while True:
                st_ = c.step(st_, *zin)
                zin = gen.send(st_.pwm)
        except StopIteration:
            pass
        for zin in adversarial_inputs(p, rng, 250):
            st_ = c.step(st_, *zin)
            s = c.to_fstate(st_)
            for field, key in checks.items():
                x = getattr(s, field)
                m = max(abs(v) for v in x) if isinstance(x, tuple) else abs(x)
                lo, hi, frac = sig(key)
                real = m * 2.0 ** -frac
                assert real <= max(abs(lo), abs(hi)) * 1.25, (corner, field, real)
                worst[field] = max(worst[field], real / max(abs(lo), abs(hi)))
        assert c.to_fstate(st_).sat_events == 0, corner
    assert len(corners) == 2 ** len(p.tunable) and all(w > 0 for w in worst.values())


# ---- the float reference, the adapters and sim -------------------------------------------------
def test_float_reference_and_adapter_tunable_semantics():
    from host.controllers import make_controller

    p = load_profile("paper")
    for kind in ("abc", "c", "fixed"):
        ctl = make_controller(kind, p)
        st0 = ctl.init()
        assert [t.param for t in ctl.tunables] == ["ABC_LAMBDA", "ABC_GAMMA", "ABC_KAPPA", "ABC_EPSILON"]
        assert ctl.tunable_get(0) == pytest.approx(0.6)
        assert not ctl.tunable_set(0, 1.3) and not ctl.tunable_set(0, float("nan")) and not ctl.tunable_set(9, 0.6)
        assert ctl.tunable_get(0) == pytest.approx(0.6)
        st1, out0 = ctl.step(st0, 0.52, 0.65)
        assert ctl.tunable_set(0, 1.1) and ctl.tunable_get(0) == pytest.approx(1.1)
        st2, out1 = ctl.step(st1, 0.52, 0.65)
        ref = make_controller(kind, p)
        r1, _ = ref.step(ref.init(), 0.52, 0.65)
        _, rout = ref.step(r1, 0.52, 0.65)
        assert out1.s != rout.s, kind                                 # lambda moved s at once
        ctl.init()
        assert ctl.tunable_get(0) == pytest.approx(0.6), kind       # init: the profile's value again
    pid = make_controller("pid", load_profile("pid"))
    pid.init()
    assert [t.param for t in pid.tunables] == ["PID_KP", "PID_KI", "PID_KD"] and pid.tunable_set(0, 900.0)


def test_sim_changes_a_gain_mid_run():
    from host.controllers import make_controller
    from host.plant import load_plant
    from host.sim import simulate

    p, plant = load_profile("paper"), load_plant()
    base = simulate(p, plant, make_controller("c", p), 0.5, [(0.0, 0.65)], 20.0)
    tuned = simulate(p, plant, make_controller("c", p), 0.5, [(0.0, 0.65)], 20.0,
                     gain_changes=[(10.0, "ABC_LAMBDA", 1.2)])
    k = int(round(10.0 / p.dt))
    assert (base.pwm[:k] == tuned.pwm[:k]).all() and (base.pwm[k:] != tuned.pwm[k:]).any()
    with pytest.raises(Exception, match=r"refused: outside its box \[0.3, 1.2\]"):
        simulate(p, plant, make_controller("c", p), 0.5, [(0.0, 0.65)], 2.0, gain_changes=[(1.0, "ABC_LAMBDA", 2.0)])


def test_verify_changes_gains_and_reports_how_many():
    from host.verify import verify

    for name in ("paper", "pid"):
        res = verify(load_profile(name), 3000, runs=3, seed=5)
        j = res.as_json()
        assert res.mismatch is None and res.saturation_events == 0
        assert j["gain_changes"] >= 3 and j["gain_changes"] + j["gain_refusals"] >= 3


def test_the_paper_profile_at_its_defaults_is_the_published_law():
    """The paper's gains (section 4.1: lambda 0.6, gamma 0.01, kappa 0.1, epsilon 0.1) are the defaults,
    and every constant the C derives from them at abc_init is the published value to float32 precision
    (plus the format's half LSB)."""
    p = load_profile("paper")
    assert (S(p).lam, S(p).gamma, S(p).kappa, S(p).epsilon) == (0.6, 0.01, 0.1, 0.1)
    d = variant_for(p).design(p)
    c = CController(p)
    gains = c.to_fstate(c.init()).gains
    n = len(d.slots)
    dflt = {"lambda": 0.6, "gamma": 0.01, "kappa": 0.1, "epsilon": 0.1}
    assert set(d.slots) == set(dflt)
    # each run-time constant is c k^p of one gain (2 lambda, lambda^2, 1/epsilon, dt gamma, dt kappa, ...)
    assert {(g.source, g.power) for g in d.gains.values()} >= {("lambda", 1), ("lambda", 2), ("epsilon", -1),
                                                                ("gamma", 1), ("kappa", 1)}
    for i, (name, g) in enumerate(d.gains.items()):
        want = g.factor * dflt[g.source] ** g.power
        got = gains[n + i] * 2.0 ** -g.frac
        assert abs(got - want) <= want * 2**-22 + 2.0 ** -(g.frac + 1) * 1.0001, name