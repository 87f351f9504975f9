"""The operations the generated C emits without a clamp test (codegen/fixed_design.py plain_ops,
front_plain, surface_plain; docs/fixed-point.md "Plain operations").

The proofs are integer bounds from the analysis' premises; these tests check (1) the flags the
bundled profiles get and that a violated bound turns a flag off, (2) the premises and bounds on
twin runs at the limits (adversarial inputs), and (3) that the saturating fallback the templates
emit when a proof fails compiles and matches the twin bit for bit.
"""
from __future__ import annotations

import random

import pytest

from codegen import fixed_design
from codegen.fixed_design import INT32_MAX, design, plain_ops
from codegen.fixed_reference import FixedABC
from codegen.generate import render
from codegen.profile import load_profile
from codegen.profile_cases import variant_profiles
from host.verify import adversarial_inputs, closed_loop_inputs

ALL_PLAIN = {"MEMB": True, "THETA": True, "FRONT": True, "SURF": True}


@pytest.mark.parametrize("name", ["paper", "rules25", "robust", "paper50"])
def test_bundled_profiles_prove_every_plain_operation(name):
    variants = variant_profiles()
    p = variants[name] if name in variants else load_profile(name)
    d = design(p)
    assert d.plain == ALL_PLAIN
    assert all(0 < b <= INT32_MAX for k, b in d.bounds.items() if k != "THETA_LEAK"), d.bounds


def test_a_violated_bound_turns_the_flag_off():
    d = design(load_profile("paper"))
    row = d.ints["CENTRES"][0]
    d.ints["CENTRES"][0] = [-(1 << 31) + 1, 0, (1 << 31) - 1]  # c_last - c_0 > INT32_MAX
    d.ints["OM1_R"] = INT32_MAX // 2                           # the ball's theta bound > INT32_MAX
    plain_ops(d)
    assert d.plain["MEMB"] is False and d.plain["THETA"] is False
    d.ints["CENTRES"][0] = row
    assert d.plain["FRONT"] is True  # unaffected


def test_premises_and_bounds_hold_at_the_limits():
    """|theta| at the start of a step <= THETA_T, |s| within its analysed bound, no clamp, on
    closed-loop and adversarial twin runs (the lockstep's own input generators)."""
    p = load_profile("paper")
    tw = FixedABC(p)
    d = tw.d
    t_b = d.bounds["THETA_T"]
    s_b = fixed_design._sig_bound(d, "s")
    rng = random.Random(5)
    worst_t = worst_s = 0
    for gen_f, n in ((closed_loop_inputs, 1500), (adversarial_inputs, 1500)):
        st = tw.init()
        gen = gen_f(p, rng, n)
        try:
            zin = next(gen)
            while True:
                worst_t = max(worst_t, max(abs(t) for t in st.theta))
                st = tw.step(st, *zin)
                worst_s = max(worst_s, abs(st.s))
                zin = gen.send(st.pwm) if gen_f is closed_loop_inputs else next(gen)
        except StopIteration:
            pass
        assert st.sat_events == 0
    assert 0 < worst_t <= t_b and 0 < worst_s <= s_b, (worst_t, t_b, worst_s, s_b)


def test_saturating_fallback_compiles_and_matches_the_twin(monkeypatch):
    """With every proof withdrawn the templates emit the saturating primitives; that C is 0 LSB
    against the twin too (host build, short lockstep)."""
    from host.verify import verify

    def none_plain(d):
        d.plain.update({k: False for k in ALL_PLAIN})

    monkeypatch.setattr(fixed_design, "plain_ops", none_plain)
    p = load_profile("paper")
    src = render(p)["abc_controller.c"]
    assert "abcq_mul_q_fit(st->z - st->r" not in src and "abcq_sub_sat(xc, c[j], sat)" in src
    assert "abcq_add_sat(st->theta[k], abcq_mul_q(ga" in src
    r = verify(p, 400, runs=2, seed=3)
    assert r.max_lsb_diff == 0 and r.steps == 400
