"""The ABC law module's equations on its own signals, the projection properties, and the shared front end's
functions (estimator, shaping) that the cascade keeps in codegen/reference.py."""
import math
import random

import numpy as np
import pytest

from codegen import reference as R
from codegen.profile import load_profile
from codegen.laws.abc_profile import settings as S


def _abc():
    from codegen.law.design import FloatController

    p = load_profile()
    return p, FloatController(p, "abc")


def _random_states(p, n, seed):
    """Started states of the ABC law: filters anywhere in the sensor range, Theta-hat inside the ball,
    D_m-hat inside [0, omega2]."""
    rng = random.Random(seed)
    for _ in range(n):
        th = [rng.uniform(-1, 1) for _ in range(S(p).n_rules)]
        k = rng.uniform(0, 1) * S(p).omega1 / max(1e-9, math.sqrt(sum(t * t for t in th)))
        st_ = {"started": True, "z": rng.uniform(0, 3e6), "v": rng.gauss(0, 2e5), "a": rng.gauss(0, 2e5),
               "r": rng.uniform(0, 3e6), "r1": rng.gauss(0, 1e5), "dm": rng.uniform(0, S(p).omega2),
               **{f"theta{i}": t * k for i, t in enumerate(th)}}
        yield st_, {"zm": float(rng.randrange(0, 3_000_000)), "zd": float(rng.randrange(0, 3_000_000))}


def test_the_abc_law_signals_obey_their_equations():
    """Eqs. (20)-(31) checked on the law module's own signals from random states: the sliding surface,
    sat and s_eps (21), Wang's convex combination (|Theta-hat^T Xi| <= max |theta_l|), the control law
    (28), the translation (31) never strictly inside the dead-zone, the saturation (17), and the
    adaptive laws (29)-(30) keeping Theta-hat in its ball and D_m-hat in [0, omega2]."""
    p, c = _abc()
    lam, eps = S(p).lam, S(p).epsilon
    for st_, inputs in _random_states(p, 2000, 4):
        new, sig = c.law.step(st_, inputs)
        assert sig["s"] == pytest.approx(sig["e2"] + 2 * lam * sig["e1"] + lam * lam * sig["e"], rel=1e-12, abs=1e-9)
        satv = max(-1.0, min(1.0, sig["s"] / eps))
        assert sig["satv"] == pytest.approx(satv, abs=1e-12)
        assert sig["s_eps"] == pytest.approx(sig["s"] - eps * satv, abs=1e-9)
        if abs(sig["s"]) <= eps:
            assert sig["s_eps"] == 0.0 or abs(sig["s_eps"]) < 1e-12
        theta = [st_[f"theta{i}"] for i in range(S(p).n_rules)]
        assert abs(sig["fz"]) <= max(abs(t) for t in theta) * (1 + 1e-12) + 1e-12
        assert sig["u_c0"] == pytest.approx(-sig["fz"] - st_["dm"] * sig["satv"], abs=1e-9)
        assert not (p.u_l < sig["u_c"] < p.u_r)
        assert sig["u_c"] == pytest.approx(sig["u_c0"] + (p.u_r if sig["u_c0"] >= 0 else p.u_l))
        assert p.u_cl <= sig["u"] <= p.u_cr and sig["u"] == min(max(sig["u_c"], p.u_cl), p.u_cr)
        assert math.sqrt(sum(new[f"theta{i}"] ** 2 for i in range(S(p).n_rules))) <= S(p).omega1 * (1 + 1e-12)
        assert 0.0 <= new["dm"] <= S(p).omega2


def test_the_memberships_clamp_far_inputs_to_the_outer_set():
    """An error far beyond the outer centre is taken at the outer centre: e and e' both far out give the
    corner rule its weight at the corner, 1 / prod_i (sum_j mu_ij(c_last)), whatever how far."""
    p, c = _abc()
    st_ = {"started": True, "z": 9e6, "v": 5e6, "a": 0.0, "r": 0.0, "r1": 0.0, "dm": 0.0,
           **{f"theta{i}": 0.0 for i in range(S(p).n_rules)}}
    st_[f"theta{S(p).n_rules - 1}"] = 5.0        # the last rule: the last set of each input
    share = 1.0
    for cs, w in zip(S(p).centres, S(p).widths):
        share /= sum(math.exp(-0.5 * ((cs[-1] - cj) / w) ** 2) for cj in cs)
    _, sig = c.law.step(st_, {"zm": 9e6, "zd": 0.0})
    assert sig["fz"] == pytest.approx(5.0 * share, rel=1e-9)
    st_["z"], st_["v"] = 9.5e6, 8e6                                      # further out: the same
    assert c.law.step(st_, {"zm": 9.5e6, "zd": 0.0})[1]["fz"] == pytest.approx(5.0 * share, rel=1e-9)


def test_abc_step_is_pure():
    p, c = _abc()
    s0 = c.init()
    a = c.step(s0, 0.5, 0.6)
    b = c.step(s0, 0.5, 0.6)
    assert a == b
    s1, _ = a
    assert c.step(s1, 0.51, 0.6) == c.step(s1, 0.51, 0.6)


def test_abc_output_bounded_for_any_input():
    p, c = _abc()
    st_, rng = c.init(), random.Random(9)
    for _ in range(3000):
        st_, out = c.step(st_, rng.uniform(-1, 20), rng.uniform(0, 10))
        assert p.u_cl <= out.u <= p.u_cr
        assert not (p.u_l < out.u < p.u_r)
        assert abs(out.u_c0) <= S(p).omega1 + S(p).omega2 + 1e-9


def test_saturation():
    assert R.saturation(100.0, -65.5, 32.5) == 32.5 and R.saturation(-100.0, -65.5, 32.5) == -65.5
    assert R.saturation(3.0, -65.5, 32.5) == 3.0


def test_estimator_poles_are_where_the_gains_say():
    dt, f = 0.05, 0.8
    g, h, k = R.estimator_gains(f, dt)
    F = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
    K = np.array([[g], [h / dt], [2 * k / dt**2]])
    H = np.array([[1.0, 0, 0]])
    eig = np.linalg.eigvals((np.eye(3) - K @ H) @ F)
    theta = math.exp(-2 * math.pi * f * dt)
    assert np.allclose(np.abs(eig), theta, atol=2e-3)


def test_estimator_survives_quantisation_where_double_difference_does_not():
    # a constant-acceleration trajectory sampled by a 2 mm-quantised, 2 mm-noisy sensor
    dt, rng = 0.05, random.Random(5)
    gains = R.estimator_gains(0.8, dt)
    est = R.Estimate()
    errs_v, errs_a, dd = [], [], []
    zs = []
    for k in range(1200):
        t = k * dt
        z_true, v_true, a_true = 0.5 + 0.02 * math.sin(0.3 * t), 0.006 * math.cos(0.3 * t), -0.0018 * math.sin(0.3 * t)
        zm = round((z_true + rng.gauss(0, 0.002)) / 0.002) * 0.002
        zs.append(zm)
        est = R.estimator_update(est, zm, gains, dt) if k else R.Estimate(zm)
        if k > 200:
            errs_v.append(est.v - v_true)
            errs_a.append(est.a - a_true)
            dd.append((zs[-1] - 2 * zs[-2] + zs[-3]) / dt**2 - a_true)
    rms = lambda x: math.sqrt(sum(y * y for y in x) / len(x))  # noqa: E731
    assert rms(errs_v) < 0.01          # m/s
    assert rms(errs_a) < rms(dd) / 50   # the plain double difference is useless here
    assert rms(errs_a) < 0.05           # m/s^2


def test_reference_filter_reaches_setpoint_without_overshoot():
    ref = R.Reference(0.5)
    zs = []
    for _ in range(400):
        ref = R.reference_update(ref, 0.65, 1.2, 0.05, "filter")
        zs.append(ref.r)
    assert max(zs) <= 0.65 + 1e-6 and abs(zs[-1] - 0.65) < 1e-4
    assert R.reference_update(ref, 0.8, 1.2, 0.05, "step") == R.Reference(0.8, 0.0, 0.0)
