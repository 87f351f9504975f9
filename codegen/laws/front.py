"""The front end the bundled laws share, in the law language: the measured depth and the set-point
(integer µm, clamped to the sensor's range), the alpha-beta-gamma estimator (Remark 2) and the
set-point shaping filter.  Depths in µm, rates in µm/s, accelerations in µm/s^2."""
from __future__ import annotations

import math

from codegen.law import select


def estimator_gains(bandwidth_hz: float, dt: float) -> tuple[float, float, float]:
    """(g, h, k) of the critically damped fading-memory alpha-beta-gamma filter: all three poles of
    the estimation error at theta = exp(-2 pi f dt) (Morrison's fading-memory filter of degree 2)."""
    th = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
    return 1.0 - th**3, 1.5 * (1.0 - th) ** 2 * (1.0 + th), 0.5 * (1.0 - th) ** 3


def inputs(L, p):
    """zm, zd: the depth and the set-point the firmware hands the step (µm), clamped to the sensor range."""
    lo, hi = (x * 1e6 for x in p.depth_range_m)
    zm = L.input("zm", math.ceil(lo), math.floor(hi), "µm", "depth input after the range clamp")
    zd = L.input("zd", math.ceil(lo), math.floor(hi), "µm", "set-point input after the range clamp")
    return zm, zd


def estimator(L, p, zm):
    """z-hat, v-hat, a-hat after the step: started at the first measurement (rates 0), then the
    predict-correct step.  A linear filter block (its bound: the l1 norm of its impulse response)."""
    g, h, k = estimator_gains(p.estimator_bandwidth_hz, p.dt)
    dt = p.dt
    z = L.state("z", unit="µm", doc="depth estimate z-hat")
    v = L.state("v", unit="µm/s", doc="rate estimate v-hat")
    a = L.state("a", unit="µm/s^2", doc="acceleration estimate a-hat")
    with L.eq("R2", "alpha-beta-gamma estimator: predict, then correct by the residual (Remark 2)"):
        zp = z + dt * v + 0.5 * dt * dt * a
        vp = v + dt * a
        res = zm - zp
        z_e = zp + g * res
        v_e = vp + (h / dt) * res
        a_e = a + (2.0 * k / (dt * dt)) * res
        z_n = select(L.started, z_e, zm)
        v_n = select(L.started, v_e, 0.0)
        a_n = select(L.started, a_e, 0.0)
    L.next(z, z_n)
    L.next(v, v_n)
    L.next(a, a_n)
    L.filter("estimator", (z, v, a), zm)
    return z_n, v_n, a_n


def shaping(L, p, zd, zm):
    """r, r', r'': the critically damped second-order shaping of the set-point (semi-implicit Euler),
    started at the first measurement; or the raw set-point with shaping = "step"."""
    if p.reference_shaping == "step":
        with L.eq("RS", "raw set-point (shaping = step)"):
            return L.let("r", zd + 0.0, "µm", "the set-point, unshaped"), L.wrap(0.0), L.wrap(0.0)
    wn, dt = p.reference_wn, p.dt
    r = L.state("r", unit="µm", doc="shaped set-point r")
    r1 = L.state("r1", unit="µm/s", doc="its rate r'")
    with L.eq("RF", "r'' = wn^2 (z_d - r) - 2 wn r', then r' and r by semi-implicit Euler"):
        r0 = select(L.started, r, zm)
        r10 = select(L.started, r1, 0.0)
        r2 = wn * wn * (zd - r0) - 2.0 * wn * r10
        r1n = r10 + dt * r2
        rn = r0 + dt * r1n
    L.next(r, rn)
    L.next(r1, r1n)
    L.filter("shaping", (r, r1), zd)
    return rn, r1n, r2
