"""The extended ABC ([extensions], codegen/profiles/robust.toml): every switch off is the paper's law
bit for bit; the switches on keep the command in the band and the estimates bounded; the fixed
twin and the generated C agree to 0 LSB; the increment form is the integral form's law.  One law module
(codegen/laws/abc.py) with its switches."""
import math
import random

import pytest

from codegen.law.design import FloatController, fixed_design
from codegen.profile import EXT_DEFAULTS, ProfileError, load_profile
from codegen.variants import variant_for
from host import verify as V
from codegen.laws.abc_profile import settings as S


def ABC(p):
    return FloatController(p, "abc")


def _drive(ctl, n=1500, seed=3):
    """Step a controller with a random walk of depths and set-point jumps; yield (state, out)."""
    rng = random.Random(seed)
    st, z, zd = ctl.init(), 0.5, 0.6
    for k in range(n):
        z = min(max(z + rng.gauss(0.0, 0.01), 0.0), 3.0)
        if k % 200 == 0:
            zd = rng.uniform(0.2, 1.5)
        st, out = ctl.step(st, z, zd)
        yield st, out


def test_paper_has_the_default_extensions_and_its_law():
    paper, robust = load_profile("paper"), load_profile("robust")
    assert paper.ext == EXT_DEFAULTS and not paper.extended and paper.law == "abc"
    assert robust.controller == "abc" and robust.extended and robust.law == "abc"
    assert variant_for(robust).law == "abc" and variant_for(paper).law == "abc"
    ext = {"b", "e_prev", "e1_prev", "dl"}
    assert ext <= set(fixed_design(robust).g.law.decls) and not ext & set(fixed_design(paper).g.law.decls)


def test_extensions_at_their_defaults_are_the_paper_law_bit_for_bit():
    paper = load_profile("paper")
    explicit = paper.with_changes(extensions=dict(EXT_DEFAULTS))
    assert explicit.law == "abc" and not explicit.extended
    a = [o for _, o in _drive(ABC(paper), 800)]
    b = [o for _, o in _drive(ABC(explicit), 800)]
    assert a == b


@pytest.mark.parametrize("switch", [{"trim": False}, {"adaptation": "integral", "antiwindup": False}, {"projection": "ball"},
                                    {"leakage_per_s": 0.0}, {"clip_command": False, "antiwindup": False}, {}])
def test_command_in_band_and_estimates_bounded(switch):
    p = load_profile("robust")
    p = p.with_changes(extensions=switch) if switch else p
    x = p.ext
    ctl = ABC(p)
    n_clip = 0
    for st, out in _drive(ctl, 3000, seed=11):
        assert p.u_cl <= out.u <= p.u_cr
        assert not (p.u_l < out.u < p.u_r)                    # never strictly inside the dead-zone
        theta = [st[f"theta{i}"] for i in range(S(p).n_rules)]
        assert 0.0 <= st["dm"] <= S(p).omega2
        assert abs(st.get("b", 0.0)) <= x["omega0_us"] + 1e-12
        if x["projection"] == "box":
            assert max(abs(t) for t in theta) <= S(p).omega1 + 1e-12
        else:
            assert math.sqrt(sum(t * t for t in theta)) <= S(p).omega1 * (1 + 1e-12)
        if x["clip_command"]:
            assert -(p.u_l - p.u_cl) <= out.u_c0 <= p.u_cr - p.u_r
            n_clip += out.u_c0 in (-(p.u_l - p.u_cl), p.u_cr - p.u_r)
    if not switch:
        assert n_clip > 0  # the drive reached the clip: the bound was exercised


def test_increment_form_sums_to_the_integral_of_s_eps():
    """For a smooth e(t), the law's increments dl add up to the integral of s_eps, s = e'' + 2 lambda e' +
    lambda^2 e (eq. 20): the sum of dt s_eps over the law's own e, e', e'' (the rectangle rule)."""
    p = load_profile("robust").with_changes(extensions={"antiwindup": False, "clip_command": False})
    c = ABC(p)
    law, st = c.law, c.init()
    total = integral = 0.0
    for k in range(4000):
        t = k * p.dt
        zm = round(1e6 * (1.0 + 0.3 * math.sin(0.35 * t)))
        st, sig = law.step(st, {"zm": zm, "zd": 1_000_000})
        if k > 400:                        # past the estimator's start
            total += sig["dl"]
            integral += p.dt * sig["s_eps"]
    assert abs(integral) > 50.0
    assert abs(total - integral) < 0.03 * abs(integral), (total, integral)


def test_fixed_twin_and_c_zero_lsb():
    res = V.verify(load_profile("robust"), steps=3000, runs=3, seed=5)
    assert res.mismatch is None, res.mismatch
    assert res.max_lsb_diff == 0 and res.saturation_events == 0


def test_design_covers_the_new_terms():
    p = load_profile("robust")
    F = fixed_design(p)
    r = {d.name: F.ranges[d.node.id] for d in F.g.states + F.g.signals}
    assert {"dl", "b"} <= set(r)
    assert r["b"][1] >= p.ext["omega0_us"] and r["b"][0] <= -p.ext["omega0_us"]
    assert r["u_c0"] == (pytest.approx(-(p.u_l - p.u_cl)), pytest.approx(p.u_cr - p.u_r))   # the command clip


def test_fixed_twin_follows_the_float_law_in_closed_loop():
    from host.controllers import make_controller
    from host.metrics import window_metrics
    from host.plant import load_plant
    from host.sim import simulate

    p = load_profile("robust")
    rm = [window_metrics(simulate(p, load_plant(), make_controller(k, p), 0.5, [(0.0, 0.65)], 60.0, warmup=60.0),
                         0.0, 60.0)["rmse_m"] for k in ("abc", "fixed")]
    assert abs(rm[0] - rm[1]) < 0.003, rm


@pytest.mark.parametrize("ext, msg", [({"trm": True}, r"unknown key \[extensions\] trm"),
                                      ({"omega0_us": 0.0}, "omega0_us > 0"),
                                      ({"omega0_us": 60.0}, "exceeds"),
                                      ({"clip_command": False}, "antiwindup = true needs"),
                                      ({"projection": "sphere"}, "projection")])
def test_bad_extensions_are_refused_with_the_key(ext, msg):
    with pytest.raises(ProfileError, match=msg):
        load_profile("robust").with_changes(extensions=ext)


def test_the_feedforward_and_its_adapted_scale_are_designed_in_fixed_point():
    p = load_profile("robust").with_changes(extensions={"feedforward": True, "ff_adapt_gamma": 0.001})
    F = fixed_design(p)
    assert {"phi", "c_ff"} <= set(F.g.law.decls)
    res = V.verify(p, steps=1500, runs=2, seed=6)
    assert res.mismatch is None and res.max_lsb_diff == 0
