"""Python float64 reference of the depth controllers that are not law modules.

The paper's ABC (eqs. 17, 20-31, and its extensions), the PID baseline and the ADRC are law modules
(codegen/laws): their float64 reference is derived from one trace of the module (codegen/law), and
`make_controller("abc" | "pid" | "law", ...)` returns it.  What stays here is the ArduSub-style
depth-hold cascade (the baseline of the paper's comparison, not generated into C) on the same
estimator and reference shaping, and the controllers' common step output.

Conventions: SI internally (m, s), depth z positive down; PWM as an increment u in µs around
neutral; a positive u pushes the vehicle down.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .profile import Profile

# --------------------------------------------------------------------------- helpers


def clamp(x: float, lo: float, hi: float) -> float:
    """Clamp x to [lo, hi]."""
    return lo if x < lo else hi if x > hi else x


# --------------------------------------------------------------------------- estimator


def estimator_gains(bandwidth_hz: float, dt: float) -> tuple[float, float, float]:
    """Gains (g, h, k) of the critically damped fading-memory alpha-beta-gamma filter.

    All three poles of the estimation error sit at theta = exp(-2 pi f dt) (Morrison's
    fading-memory polynomial filter of degree 2):
    g = 1 - theta^3, h = 1.5 (1 - theta)^2 (1 + theta), k = 0.5 (1 - theta)^3.
    """
    th = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
    return 1.0 - th**3, 1.5 * (1.0 - th) ** 2 * (1.0 + th), 0.5 * (1.0 - th) ** 3


@dataclass(frozen=True)
class Estimate:
    """Depth, rate and acceleration estimates (m, m/s, m/s^2)."""

    z: float = 0.0
    v: float = 0.0
    a: float = 0.0


def estimator_update(est: Estimate, z_meas: float, gains: tuple[float, float, float], dt: float) -> Estimate:
    """One predict-correct step of the alpha-beta-gamma filter (Remark 2: derivatives from depth)."""
    g, h, k = gains
    zp = est.z + dt * est.v + 0.5 * dt * dt * est.a
    vp = est.v + dt * est.a
    r = z_meas - zp
    return Estimate(zp + g * r, vp + (h / dt) * r, est.a + (2.0 * k / (dt * dt)) * r)


# --------------------------------------------------------------------------- reference


@dataclass(frozen=True)
class Reference:
    """Shaped set-point z_d and its first two derivatives (m, m/s, m/s^2)."""

    r: float = 0.0
    r1: float = 0.0
    r2: float = 0.0


def reference_update(ref: Reference, z_d: float, wn: float, dt: float, shaping: str) -> Reference:
    """Critically damped 2nd-order shaping filter r'' = wn^2 (z_d - r) - 2 wn r' (semi-implicit Euler).

    With shaping = "step" the set-point passes raw (r = z_d, r' = r'' = 0).
    """
    if shaping == "step":
        return Reference(z_d, 0.0, 0.0)
    r2 = wn * wn * (z_d - ref.r) - 2.0 * wn * ref.r1
    r1 = ref.r1 + dt * r2
    return Reference(ref.r + dt * r1, r1, r2)


# --------------------------------------------------------------------------- the controllers' common parts


def saturation(u_c: float, u_cl: float, u_cr: float) -> float:
    """Eq. (17): u = sat(u_c) to [u_cl, u_cr]."""
    return clamp(u_c, u_cl, u_cr)


def feedforward_us(p: Profile, ref: Reference) -> float:
    """[extensions] feedforward: the shaped set-point's motion through the nominal model,
    ((m + m_a) r'' + d_l r') / g (µs; positive pushes down); 0 when off."""
    x = p.ext
    if not x["feedforward"]:
        return 0.0
    return (x["ff_mass_kg"] * ref.r2 + x["ff_damping_n_s_per_m"] * ref.r1) / x["ff_gain_n_per_us"]


@dataclass(frozen=True)
class StepOut:
    """Signals of one controller step (lengths in the profile's length unit, commands in µs)."""

    e: float
    e1: float
    e2: float
    s: float
    s_eps: float
    u_c0: float
    u: float
    pwm: float
    theta_norm: float
    d_m: float
    z_hat: float
    z_ref: float


@dataclass(frozen=True)
class CascadeState:
    started: bool
    est: Estimate
    ref: Reference
    acc_err_f: float  # filtered acceleration error, cm/s^2
    integ: float      # accel-PID integrator, throttle*1000
    thr_f: float      # filtered throttle, [-1, 1]


def lowpass_alpha(fc_hz: float, dt: float) -> float:
    """First-order low-pass coefficient as ArduPilot computes it: dt / (dt + 1/(2 pi fc))."""
    return dt / (dt + 1.0 / (2.0 * math.pi * fc_hz))


# ArduSub's stock Sub gains (ArduPilot source, AC_PosControl / Sub parameters PSC_POSZ_P, PSC_VELZ_P,
# PSC_ACCZ_P/I/D/IMAX/FILT; docs/sources.md (ArduSub depth hold)).
ARDUSUB_STOCK = {"pos_p": 3.0, "vel_p": 8.0, "acc_p": 0.5, "acc_i": 0.1, "acc_d": 0.0, "acc_imax": 100.0,
                 "acc_filter_hz": 20.0, "throttle_filter_hz": 2.0}


class ArduSubCascade:
    """ArduSub-style depth hold: position P -> velocity P -> acceleration PID -> linear PWM map.

    Units follow ArduPilot (cm, cm/s, cm/s^2; PID output in throttle*1000), NED here
    (down positive).  Throttle in [-1, 1] maps linearly to u = throttle * pwm_span_us; no
    dead-zone compensation.  The acceleration feedback is the estimator's (the vehicle
    has no IMU in this model).
    """

    name = "ArduSub"

    def __init__(self, profile: Profile, stock: bool = False):
        self.p = profile
        self.gains = estimator_gains(profile.estimator_bandwidth_hz, profile.dt)
        self.g = dict(profile.ardusub)
        if stock:
            self.g.update(ARDUSUB_STOCK)
            self.name = "ArduSub_default"

    def init(self) -> CascadeState:
        return CascadeState(False, Estimate(), Reference(), 0.0, 0.0, 0.0)

    def step(self, st: CascadeState, z_meas: float, z_d: float) -> tuple[CascadeState, StepOut]:
        p, g = self.p, self.g
        if not st.started:
            st = replace(st, started=True, est=Estimate(z_meas), ref=Reference(z_meas) if p.reference_shaping == "filter" else Reference(z_d))
        else:
            st = replace(st, est=estimator_update(st.est, z_meas, self.gains, p.dt))
        ref = reference_update(st.ref, z_d, p.reference_wn, p.dt, p.reference_shaping)
        vmax = g["speed_max_m_s"] * 100.0
        vel_t = ref.r1 * 100.0 + clamp(g["pos_p"] * (ref.r - st.est.z) * 100.0, -vmax, vmax)
        acc_t = ref.r2 * 100.0 + g["vel_p"] * (vel_t - st.est.v * 100.0)
        err = acc_t - st.est.a * 100.0
        a_f = st.acc_err_f + lowpass_alpha(g["acc_filter_hz"], p.dt) * (err - st.acc_err_f)
        d_term = g["acc_d"] * (a_f - st.acc_err_f) / p.dt
        pid = g["acc_p"] * a_f + st.integ + d_term
        thr_raw = pid * 0.001
        thr_f = st.thr_f + lowpass_alpha(g["throttle_filter_hz"], p.dt) * (thr_raw - st.thr_f)
        thr = clamp(thr_f, -1.0, 1.0)
        u_c0 = thr * g["pwm_span_us"]
        if p.ext["feedforward"]:
            u_c0 = u_c0 + feedforward_us(p, ref)
        u = saturation(u_c0, p.u_cl, p.u_cr)
        # integrator stops at the output limits (ArduPilot's limit flags)
        at_top, at_bottom = u >= p.u_cr, u <= p.u_cl
        integ = st.integ
        if not ((at_top and a_f > 0) or (at_bottom and a_f < 0)):
            integ = clamp(integ + g["acc_i"] * a_f * p.dt, -g["acc_imax"], g["acc_imax"])
        e = st.est.z - ref.r
        out = StepOut(e / p.length_unit_m, (st.est.v - ref.r1) / p.length_unit_m, 0.0, 0.0, 0.0, u_c0, u,
                      p.neutral_us + u, abs(integ), 0.0, st.est.z, ref.r)
        return CascadeState(True, st.est, ref, a_f, integ, thr_f), out


CONTROLLERS = ("abc", "abc-woc", "pid", "ardusub", "ardusub-stock", "law")


def make_controller(kind: str, profile: Profile):
    """Build a controller by CLI name: abc (with compensation), abc-woc, pid, ardusub, ardusub-stock, law
    (the float64 reference of the profile's law module)."""
    if kind in ("abc", "abc-woc"):    # the ABC's law module (codegen/laws/abc.py); -woc: without eq. (31)
        from .law.design import FloatController

        if kind == "abc-woc":
            profile = profile.with_changes(thruster={"deadzone_compensation": False})
        return FloatController(profile, "abc")
    if kind == "pid":
        from .law.design import FloatController

        return FloatController(profile, "pid")
    if kind == "law":   # the float64 reference of the profile's law module (a bundled one, or --law)
        from .law.design import FloatController, law_spec
        from .laws import BUNDLED

        spec = law_spec(profile)
        if not (spec in BUNDLED or spec.endswith(".py")):
            raise ValueError(f"controller law: profile {profile.name!r} flies the hand-written {spec!r}, not a law "
                             "module; give --law FILE, or use abc")
        return FloatController(profile, spec)
    if kind == "ardusub":
        return ArduSubCascade(profile)
    if kind == "ardusub-stock":
        return ArduSubCascade(profile, stock=True)
    raise ValueError(f"controller {kind!r} unknown; use one of: {', '.join(CONTROLLERS)}")
