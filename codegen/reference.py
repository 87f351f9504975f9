"""Python float64 reference of the depth controllers.

The adaptive bounded controller (ABC) of the seed paper, eqs. (20)-(31), written as one
small pure function per equation so that the fixed-point twin (codegen) and the generated
C follow the same sequence of operations.  No hidden state: every step takes a state
object and returns a new one together with the step's signals.

Conventions: SI internally (m, s), depth z positive down; PWM as an increment u in µs
around neutral; a positive u pushes the vehicle down.  The error signals e, e', e''
that the paper's gains act on are expressed in the profile's length unit
(``[units] length_unit_m``).

Also here: an ArduSub-style depth-hold cascade on the same estimator and reference shaping.  The
paper's PID baseline is a law module (codegen/laws/pid.py): its float64 reference is derived from
it (codegen/law), and `make_controller("pid", ...)` returns that.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .profile import Profile

# --------------------------------------------------------------------------- helpers


def sat(x: float) -> float:
    """Unit saturation: sat(x) = x for |x| <= 1, sign(x) otherwise."""
    return 1.0 if x > 1.0 else -1.0 if x < -1.0 else x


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


# --------------------------------------------------------------------------- ABC equations


def tracking_errors(est: Estimate, ref: Reference, unit_m: float) -> tuple[float, float, float]:
    """e = z - z_d and its derivatives, in length units (eq. 20's inputs)."""
    return (est.z - ref.r) / unit_m, (est.v - ref.r1) / unit_m, (est.a - ref.r2) / unit_m


def sliding_surface(e: float, e1: float, e2: float, lam: float) -> float:
    """Eq. (20) with n = 3: s = (d/dt + lambda)^2 e = e'' + 2 lambda e' + lambda^2 e."""
    return e2 + 2.0 * lam * e1 + lam * lam * e


def tuning_error(s: float, epsilon: float) -> float:
    """Eq. (21): s_eps = s - epsilon sat(s / epsilon) (zero inside the boundary layer)."""
    return s - epsilon * sat(s / epsilon)


def memberships(x: float, centres: tuple[float, ...], width: float) -> list[float]:
    """Gaussian memberships exp(-((x - c)/sigma)^2 / 2); x clamped to the outer centres."""
    xc = clamp(x, centres[0], centres[-1])
    return [math.exp(-0.5 * ((xc - c) / width) ** 2) for c in centres]


def fuzzy_basis(mus: list[list[float]]) -> list[float]:
    """Eqs. (22)-(23): Wang's normalised basis xi_l = prod_i mu_i,l_i / sum over rules.

    Rules enumerate the cartesian product of the inputs' sets, first input outermost.
    xi_l >= 0 and sum xi_l = 1, hence ||Xi||_2 <= 1.
    """
    w = [1.0]
    for mu in mus:
        w = [a * b for a in w for b in mu]
    total = sum(w)
    return [x / total for x in w]


def fuzzy_output(theta: tuple[float, ...], xi: list[float]) -> float:
    """Eq. (24): the approximator Theta-hat^T Xi (µs)."""
    return sum(t * x for t, x in zip(theta, xi))


def control_law(theta: tuple[float, ...], xi: list[float], d_m: float, s: float, epsilon: float) -> float:
    """Eq. (28) (typo sat(s/s) read as sat(s/epsilon)): u_c0 = -Theta-hat^T Xi - D_m-hat sat(s/epsilon)."""
    return -fuzzy_output(theta, xi) - d_m * sat(s / epsilon)


def theta_update(theta: tuple[float, ...], xi: list[float], s_eps: float, gamma: float, omega1: float, dt: float) -> tuple[float, ...]:
    """Eq. (29) in discrete time: Theta += dt gamma s_eps Xi, then project back onto ||Theta|| <= omega1."""
    t = [a + dt * gamma * s_eps * x for a, x in zip(theta, xi)]
    norm = math.sqrt(sum(a * a for a in t))
    if norm > omega1:
        f = omega1 / norm
        t = [a * f for a in t]
    return tuple(t)


def d_update(d_m: float, s_eps: float, kappa: float, omega2: float, dt: float) -> float:
    """Eq. (30): D_m-hat' = kappa |s_eps|, held in [0, omega2]."""
    return clamp(d_m + dt * kappa * abs(s_eps), 0.0, omega2)


def deadzone_translation(u_c0: float, u_l: float, u_r: float) -> float:
    """Eq. (31): shift the command past the dead-zone (u_l, u_r); u_c0 = 0 maps to u_r."""
    return u_c0 + u_r if u_c0 >= 0.0 else u_c0 + u_l


def saturation(u_c: float, u_cl: float, u_cr: float) -> float:
    """Eq. (17): u = sat(u_c) to [u_cl, u_cr]."""
    return clamp(u_c, u_cl, u_cr)


# --------------------------------------------------------------------------- controllers


@dataclass(frozen=True)
class ABCState:
    """Everything the ABC carries from one step to the next."""

    started: bool
    est: Estimate
    ref: Reference
    theta: tuple[float, ...]
    d_m: float
    b: float = 0.0        # trim b-hat, µs ([extensions] trim)
    e_prev: float = 0.0   # e and e' of the previous step ([extensions] adaptation = "increment")
    e1_prev: float = 0.0
    c_ff: float = 1.0     # the ABC's adapted scale of the feed-forward model ([extensions] ff_adapt_gamma)


FF_SCALE_MAX = 2.0


def feedforward_us(p: Profile, ref: Reference) -> float:
    """[extensions] feedforward: the shaped set-point's motion through the nominal model,
    ((m + m_a) r'' + d_l r') / g (µs; positive pushes down); 0 when off."""
    x = p.ext
    if not x["feedforward"]:
        return 0.0
    return (x["ff_mass_kg"] * ref.r2 + x["ff_damping_n_s_per_m"] * ref.r1) / x["ff_gain_n_per_us"]


def increment(e: float, e1: float, e_prev: float, e1_prev: float, satv: float, lam: float, epsilon: float,
              dt: float, hold: bool = False) -> float:
    """[extensions] adaptation = "increment": the increment over one period of the integral of s_eps,
    int s_eps dt = e' + 2 lambda e + lambda^2 int e dt - epsilon int sat(s/epsilon) dt, from the
    increments of e' and e: no integration of the estimator's e''.  `hold` ([extensions]
    antiwindup: the command clipped in the direction -e pushes it) drops the lambda^2 e dt part."""
    t = (e1 - e1_prev) + 2.0 * lam * (e - e_prev)
    if not hold:
        t = t + lam * lam * dt * e
    return t - dt * epsilon * satv


def windup_hold(u_c0: float, e: float, p: Profile) -> bool:
    """[extensions] antiwindup: u_c0 at a clip limit and the integral part (sign -e) pushing it further."""
    return p.ext["antiwindup"] and ((u_c0 >= p.u_cr - p.u_r and e < 0) or (u_c0 <= -(p.u_l - p.u_cl) and e > 0))


def theta_update_ext(theta: tuple[float, ...], xi: list[float], step: float, gamma: float, omega1: float,
                     leak: float, projection: str) -> tuple[float, ...]:
    """Theta += gamma step Xi - leak Theta (sigma-modification), then projection: onto the ball
    ||Theta|| <= omega1 (eq. 29's), or the box |theta_i| <= omega1 (per-rule bounds)."""
    t = [a - leak * a + gamma * step * x for a, x in zip(theta, xi)]
    if projection == "box":
        return tuple(clamp(a, -omega1, omega1) for a in t)
    norm = math.sqrt(sum(a * a for a in t))
    if norm > omega1:
        f = omega1 / norm
        t = [a * f for a in t]
    return tuple(t)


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


class Tunable:
    """The tunable gains of a float reference (the profile's [tunable]), as the generated C offers
    them: tunable_set(idx, value) -> bool applies a finite value inside the box from the next step on,
    tunable_get(idx) the value in force; init() puts every gain back at the profile's value.  The
    reference keeps the value in float64 (the C rounds it to float32)."""

    p: Profile
    p0: Profile
    law_keys: tuple[str, ...] = ()   # the gains of this controller's law ([tunable] keys)

    @property
    def tunables(self) -> tuple:
        """The profile's [tunable] gains that belong to this controller's law."""
        return tuple(t for t in self.p0.tunable if t.key in self.law_keys)

    def tunable_set(self, idx: int, value: float) -> bool:
        ts = self.tunables
        if not 0 <= idx < len(ts):
            return False
        t = ts[idx]
        v = float(value)
        if not (math.isfinite(v) and t.lo <= v <= t.hi):
            return False
        self.p = with_gain(self.p, t.key, v)
        return True

    def tunable_get(self, idx: int) -> float:
        ts = self.tunables
        if not 0 <= idx < len(ts):
            return float("nan")
        return self.p.gain_value(ts[idx].key)


def with_gain(p: Profile, key: str, value: float) -> Profile:
    """The profile with the law's gain `key` at `value` (no re-validation: the caller checked the box)."""
    from .contract import TUNABLE_BY_LAW

    g = next(g for gs in TUNABLE_BY_LAW.values() for g in gs if g.key == key)
    if g.section == "gains":
        return replace(p, **{{"lambda": "lam"}.get(key, key): value})
    if g.section == "pid":
        return replace(p, pid={**p.pid, g.value_key: value})
    return replace(p, ext={**p.ext, g.value_key: value})


class ABC(Tunable):
    """The adaptive bounded controller of the seed paper (float64 reference).

    Parameters
    ----------
    profile : Profile
    compensation : bool, optional
        Dead-zone translation (eq. 31); defaults to the profile's setting.
    """

    name = "ABC"
    law_keys = ("lambda", "gamma", "kappa", "epsilon", "trim_gamma", "leakage_per_s")

    def __init__(self, profile: Profile, compensation: bool | None = None):
        self.p = self.p0 = profile
        self.compensation = profile.deadzone_compensation if compensation is None else compensation
        self.gains = estimator_gains(profile.estimator_bandwidth_hz, profile.dt)
        L = profile.length_unit_m
        self.centres = tuple(tuple(c / L for c in row) for row in profile.fuzzy_centres)
        self.widths = tuple(w / L for w in profile.fuzzy_widths)

    def init(self) -> ABCState:
        p = self.p = self.p0
        return ABCState(False, Estimate(), Reference(), (p.theta0_us,) * p.n_rules, p.d_m0_us)

    def step(self, st: ABCState, z_meas: float, z_d: float) -> tuple[ABCState, StepOut]:
        """One control period: measured depth z_meas (m) and set-point z_d (m) -> command."""
        p = self.p
        first = not st.started
        if not st.started:  # first sample: estimator at the measurement, reference from here
            est = Estimate(z_meas, 0.0, 0.0)
            ref = Reference(z_meas, 0.0, 0.0) if p.reference_shaping == "filter" else Reference(z_d)
            st = replace(st, started=True, est=est, ref=ref)
        else:
            st = replace(st, est=estimator_update(st.est, z_meas, self.gains, p.dt))
        ref = reference_update(st.ref, z_d, p.reference_wn, p.dt, p.reference_shaping)
        e, e1, e2 = tracking_errors(st.est, ref, p.length_unit_m)
        s = sliding_surface(e, e1, e2, p.lam)
        s_eps = tuning_error(s, p.epsilon)
        inputs = {"e": e, "de": e1}
        mus = [memberships(inputs[n], c, w) for n, c, w in zip(p.fuzzy_inputs, self.centres, self.widths)]
        xi = fuzzy_basis(mus)
        if p.extended or p.ext["feedforward"]:
            return self._step_ext(st, ref, e, e1, e2, s, s_eps, xi, first)
        u_c0 = control_law(st.theta, xi, st.d_m, s, p.epsilon)
        u_c = deadzone_translation(u_c0, p.u_l, p.u_r) if self.compensation else u_c0
        u = saturation(u_c, p.u_cl, p.u_cr)
        theta = theta_update(st.theta, xi, s_eps, p.gamma, p.omega1, p.dt)
        d_m = d_update(st.d_m, s_eps, p.kappa, p.omega2, p.dt)
        new = ABCState(True, st.est, ref, theta, d_m)
        out = StepOut(e, e1, e2, s, s_eps, u_c0, u, p.neutral_us + u,
                      math.sqrt(sum(t * t for t in theta)), d_m, st.est.z, ref.r)
        return new, out

    def _step_ext(self, st: ABCState, ref: Reference, e, e1, e2, s, s_eps, xi, first: bool):
        """The extended ABC ([extensions], docs/model.md "The extended ABC"): the paper's stages with
        a trim term, the increment form of the adaptive laws, leakage, per-rule bounds and the
        command clipped to the band; every switch off is the paper's law."""
        p, x = self.p, self.p.ext
        sv = sat(s / p.epsilon)
        phi = feedforward_us(p, ref)
        u_c0 = -st.b - fuzzy_output(st.theta, xi) - st.d_m * sv + st.c_ff * phi
        if x["clip_command"]:
            u_c0 = clamp(u_c0, -(p.u_l - p.u_cl), p.u_cr - p.u_r)
        u_c = deadzone_translation(u_c0, p.u_l, p.u_r) if self.compensation else u_c0
        u = saturation(u_c, p.u_cl, p.u_cr)
        if x["adaptation"] == "increment":
            ep, e1p = (e, e1) if first else (st.e_prev, st.e1_prev)
            step = increment(e, e1, ep, e1p, sv, p.lam, p.epsilon, p.dt, windup_hold(u_c0, e, p))
        else:
            step = p.dt * s_eps
        theta = theta_update_ext(st.theta, xi, step, p.gamma, p.omega1, p.dt * x["leakage_per_s"], x["projection"])
        b = clamp(st.b + x["trim_gamma"] * step, -x["omega0_us"], x["omega0_us"]) if x["trim"] else 0.0
        d_m = d_update(st.d_m, s_eps, p.kappa, p.omega2, p.dt)
        # the adapted model: u_ff = c-hat phi, gradient step as Theta-hat's (u = -Theta^T Xi), projected on [0, 2]
        c_ff = clamp(st.c_ff - x["ff_adapt_gamma"] * phi * step, 0.0, FF_SCALE_MAX)
        new = ABCState(True, st.est, ref, theta, d_m, b, e, e1, c_ff)
        out = StepOut(e, e1, e2, s, s_eps, u_c0, u, p.neutral_us + u,
                      math.sqrt(sum(t * t for t in theta)), d_m, st.est.z, ref.r)
        return new, out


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
    if kind == "abc":
        return ABC(profile, compensation=True)
    if kind == "abc-woc":
        return ABC(profile, compensation=False)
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
