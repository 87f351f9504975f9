"""Unit tests of each equation's function of the float reference, and the projection properties."""
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from codegen import reference as R
from codegen.profile import load_profile


def test_sat():
    assert R.sat(0.3) == 0.3 and R.sat(5.0) == 1.0 and R.sat(-5.0) == -1.0


def test_sliding_surface_is_squared_operator():
    # e(t) = t^2: e' = 2t, e'' = 2 -> s = 2 + 2 lam 2t + lam^2 t^2
    lam, t = 0.6, 1.7
    assert R.sliding_surface(t * t, 2 * t, 2.0, lam) == pytest.approx(2 + 4 * lam * t + lam**2 * t * t)


def test_tuning_error_zero_inside_boundary_layer():
    eps = 0.1
    assert R.tuning_error(0.05, eps) == 0.0
    assert R.tuning_error(0.3, eps) == pytest.approx(0.2)
    assert R.tuning_error(-0.3, eps) == pytest.approx(-0.2)


def test_fuzzy_basis_is_normalised_and_nonnegative():
    rng = random.Random(3)
    centres = (-1.0, 0.0, 1.0)
    for _ in range(200):
        mus = [R.memberships(rng.uniform(-5, 5), centres, 0.4) for _ in range(2)]
        xi = R.fuzzy_basis(mus)
        assert len(xi) == 9
        assert min(xi) >= 0 and math.isclose(sum(xi), 1.0, rel_tol=1e-12)
        assert math.sqrt(sum(x * x for x in xi)) <= 1.0 + 1e-12


def test_memberships_clamp_far_inputs_to_the_outer_set():
    mu = R.memberships(1e6, (-1.0, 0.0, 1.0), 0.3)
    assert mu[-1] == 1.0 and mu[0] < 1e-9


def test_control_law_signs():
    xi = [0.0, 1.0, 0.0]
    assert R.control_law((0.0, 5.0, 0.0), xi, 2.0, 1.0, 0.1) == pytest.approx(-7.0)
    assert R.control_law((0.0, 5.0, 0.0), xi, 2.0, -1.0, 0.1) == pytest.approx(-3.0)
    assert R.control_law((0.0, 0.0, 0.0), xi, 2.0, 0.05, 0.1) == pytest.approx(-1.0)


def test_deadzone_translation_never_strictly_inside():
    for u in np.linspace(-30, 30, 601):
        v = R.deadzone_translation(float(u), -40.0, 7.0)
        assert not (-40.0 < v < 7.0)
        assert v == pytest.approx(u + (7.0 if u >= 0 else -40.0))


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


floats = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)


@settings(max_examples=2 * settings.default.max_examples, deadline=None)   # 200 by default
@given(st.lists(st.tuples(floats, st.lists(st.floats(0, 1), min_size=9, max_size=9)), min_size=1, max_size=60),
       st.floats(0.5, 30.0), st.floats(0.1, 10.0))
def test_projection_keeps_theta_in_ball(seq, omega1, omega2):
    theta = (0.0,) * 9
    d = 0.0
    for s_eps, w in seq:
        tot = sum(w) or 1.0
        xi = [x / tot for x in w]
        theta = R.theta_update(theta, xi, s_eps, 0.01, omega1, 0.05)
        d = R.d_update(d, s_eps, 0.1, omega2, 0.05)
        assert math.sqrt(sum(t * t for t in theta)) <= omega1 * (1 + 1e-12)
        assert 0.0 <= d <= omega2


def test_abc_step_is_pure():
    p = load_profile()
    c = R.ABC(p)
    s0 = c.init()
    a = c.step(s0, 0.5, 0.6)
    b = c.step(s0, 0.5, 0.6)
    assert a == b
    s1, _ = a
    assert c.step(s1, 0.51, 0.6) == c.step(s1, 0.51, 0.6)


def test_abc_output_bounded_for_any_input():
    p = load_profile()
    c = R.ABC(p)
    st_, rng = c.init(), random.Random(9)
    for _ in range(3000):
        st_, out = c.step(st_, rng.uniform(-1, 20), rng.uniform(0, 10))
        assert p.u_cl <= out.u <= p.u_cr
        assert not (p.u_l < out.u < p.u_r)
        assert abs(out.u_c0) <= p.omega1 + p.omega2 + 1e-9
