"""Fixed-point design of the ABC step: declared ranges, interval analysis, Q formats, constants.

Every signal of the controller step gets a range in real units, derived from the profile
(the sensor's depth range, the estimator and reference filters, the projection bounds
omega1 and omega2), and from it a Q format in int32: value = integer / 2^frac.  The
linear filters (estimator, reference shaping) are bounded by the l1 norm of their impulse
responses (a true bound for any input sequence inside the sensor range); everything after
them by interval arithmetic.  A profile whose signals cannot fit is refused with a line
naming the signal and its range, before anything is written.

Units in the integer domain: depth in µm (input), estimator and reference states in
µm, µm/s, µm/s^2; errors and s in the profile's length unit; memberships, basis and
sat(s/epsilon) dimensionless; Theta-hat, D_m-hat and u in µs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import fixedpoint as fx
from .profile import Profile, ProfileError
from .reference import estimator_gains

INT32_MAX = 2**31 - 1
MARGIN = 1.25          # headroom on every analysed range (covers rounding growth)
Q_SAT = 30             # sat(s/epsilon) and Xi: Q30
TABLE_STEP_LOG2 = 5    # exp(-q) table: points 1/32 apart in q


def _l1_bounds(step, n: int = 4000) -> list[tuple[float, float]]:
    """(DC gain, l1 norm of the impulse response) of each output of a linear recurrence.

    `step(state, u) -> (state, outputs)` with state starting at rest for input 0.
    """
    # DC gain: run with a constant input 1 until settled
    st, out = None, None
    for _ in range(n):
        st, out = step(st, 1.0)
    dc = list(out)
    st = None
    acc = [0.0] * len(dc)
    for k in range(n):
        st, out = step(st, 1.0 if k == 0 else 0.0)
        acc = [a + abs(o) for a, o in zip(acc, out)]
    return list(zip(dc, acc))


def estimator_l1(profile: Profile) -> dict[str, tuple[float, float]]:
    """DC gains and l1 norms from the depth input to z_p, v_p, residual, z, v, a."""
    g, h, k = estimator_gains(profile.estimator_bandwidth_hz, profile.dt)
    dt = profile.dt

    def step(st, u):
        z, v, a = st or (0.0, 0.0, 0.0)
        zp = z + dt * v + 0.5 * dt * dt * a
        vp = v + dt * a
        r = u - zp
        z2, v2, a2 = zp + g * r, vp + (h / dt) * r, a + (2 * k / dt**2) * r
        return (z2, v2, a2), (zp, vp, r, z2, v2, a2)

    names = ("zp", "vp", "res", "z", "v", "a")
    return dict(zip(names, _l1_bounds(step)))


def reference_l1(profile: Profile) -> dict[str, tuple[float, float]]:
    """DC gains and l1 norms from the set-point input to r2, r1, r (and the error z_d - r)."""
    wn, dt = profile.reference_wn, profile.dt

    def step(st, u):
        r, r1 = st or (0.0, 0.0)
        r2 = wn * wn * (u - r) - 2 * wn * r1
        r1n = r1 + dt * r2
        rn = r + dt * r1n
        return (rn, r1n), (r2, r1n, rn, u - r)

    return dict(zip(("r2", "r1", "r", "dr"), _l1_bounds(step)))


def _bound(dcl1: tuple[float, float], lo: float, hi: float) -> tuple[float, float]:
    dc, l1 = dcl1
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return dc * mid - l1 * half, dc * mid + l1 * half


@dataclass
class Signal:
    """A signal of the step: name, real range (lo, hi) in `unit`, Q frac bits, and its meaning."""

    name: str
    lo: float
    hi: float
    frac: int
    unit: str
    doc: str

    @property
    def lsb(self) -> float:
        return 2.0 ** -self.frac


@dataclass
class Const:
    """A constant: real value, Q frac bits, integer value."""

    name: str
    value: float
    frac: int
    doc: str

    @property
    def q(self) -> int:
        return fx.QFormat(self.frac, -abs(self.value), abs(self.value)).to_int(self.value)


@dataclass
class FixedDesign:
    """Q formats, shifts, constants and tables of the fixed-point ABC for one profile."""

    profile: Profile
    compensation: bool
    signals: dict[str, Signal] = field(default_factory=dict)
    consts: dict[str, Const] = field(default_factory=dict)
    ints: dict[str, int] = field(default_factory=dict)        # integer constants (shifts, limits)
    exp_table: tuple[int, ...] = ()
    slots: tuple[str, ...] = ()                                 # the law's gains: st->gains[0 ...] (float32 bits)
    gains: dict[str, "RuntimeGain"] = field(default_factory=dict)  # derived at run time: st->gains[len(slots) ...]
    plain: dict[str, bool] = field(default_factory=dict)       # operations proved not to clamp (plain_ops)
    bounds: dict[str, int] = field(default_factory=dict)       # the integer bounds of those proofs

    def f(self, name: str) -> int:
        return self.signals[name].frac

    def c(self, name: str) -> int:
        return self.consts[name].q

    # ---- the run-time gains (docs/model.md, "Tunable gains") ----------------------------------
    @property
    def n_gains(self) -> int:
        return len(self.slots) + len(self.gains)

    def gain_index(self, name: str) -> int:
        """Index in st->gains of a gain slot (its key, "lambda") or of a derived constant ("TWO_LAM")."""
        if name in self.slots:
            return self.slots.index(name)
        return len(self.slots) + list(self.gains).index(name)

    def default_bits(self) -> tuple[int, ...]:
        """The float32 bits of every slot's value at abc_init (the profile's values)."""
        return tuple(fx.f32_bits_of(self.profile.gain_value(k)) for k in self.slots)

    def derive(self, bits: tuple[int, ...]) -> tuple[int, ...]:
        """Every derived constant from the slots' float32 bits, in table order (as abc_init and
        abc_tunable_set compute them in the C: abcq_gain over the table)."""
        return tuple(fx.gain_q(bits[self.slots.index(g.source)], g.power, g.cq, g.fc, g.frac)
                     for g in self.gains.values())

    def gains_vector(self, bits: tuple[int, ...]) -> tuple[int, ...]:
        """The whole st->gains for these slot values: the bits (as int32) then the derived constants."""
        return tuple(b - (1 << 32) if b & 0x80000000 else b for b in bits) + self.derive(bits)

    def shift(self, a: str, c: str | None, out: str, extra: int = 0) -> int:
        fa = self.f(a) if a in self.signals else int(a)
        fc = (0 if c is None else self.consts[c].frac if c in self.consts else
              self.gains[c].frac if c in self.gains else int(c))
        n = fa + fc - self.f(out) + extra
        if n < 0 or n > 62:
            raise ProfileError(f"fixed-point design: shift {a}*{c}->{out} = {n} out of 0..62; adjust ranges")
        return n


def _fmt(name: str, lo: float, hi: float, unit: str, doc: str, max_frac: int = 30) -> Signal:
    try:
        q = fx.format_for_range(lo, hi, margin=MARGIN, max_frac=max_frac)
    except ValueError:
        raise ProfileError(
            f"fixed point: signal {name} range [{lo:.6g}, {hi:.6g}] {unit} does not fit int32 even with 0 "
            f"fraction bits; narrow [sensor] depth_range_m or the bounds that set it"
        ) from None
    return Signal(name, lo, hi, q.frac_bits, unit, doc)


def _const(name: str, value: float, doc: str, bits: int = 30) -> Const:
    """A constant with as many fraction bits as int32 allows (at most `bits`)."""
    a = abs(value)
    frac = bits if a == 0 else max(0, min(bits, 30 - max(0, math.ceil(math.log2(a + 1e-300)) )))
    while frac > 0 and round(a * 2**frac) > INT32_MAX:
        frac -= 1
    if round(a * 2**frac) > INT32_MAX:
        raise ProfileError(f"fixed point: constant {name} = {value:g} does not fit int32")
    return Const(name, value, frac, doc)


@dataclass
class RuntimeGain:
    """A constant derived from a gain at run time: round(c v^p 2^frac) for the gain's float32 value v
    (fixedpoint.gain_q, abcq_gain), with frac chosen for the largest value over the gain's box."""

    name: str
    source: str     # the gain ([tunable] key) it comes from
    power: int      # 1, 2 or -1
    factor: float   # c
    frac: int
    doc: str
    cq: int
    fc: int
    q_default: int  # at the profile's value
    q_max: int      # the largest over the box (v at the box's high end; the low end for p = -1)

    @property
    def value(self) -> float:
        """The default's real value (what the integer stands for)."""
        return self.q_default * 2.0 ** -self.frac

    @property
    def max_value(self) -> float:
        """The largest real value over the box, as the integer has it (rounding included)."""
        return self.q_max * 2.0 ** -self.frac


def _gain(d: FixedDesign, name: str, source: str, power: int, factor: float, doc: str, frac: int | None = None,
          fine: bool = False) -> RuntimeGain:
    """Add a derived run-time constant to `d`: its format from the box's extreme, checked to fit int32
    there (gain_q is monotone in v, so the extreme bounds every accepted value)."""
    p = d.profile
    lo, hi = p.gain_box(source)
    lo_b, hi_b = fx.f32_bits_of(lo), fx.f32_bits_of(hi)
    ext_b = lo_b if power == -1 else hi_b
    v_ext = fx.f32_value(ext_b)
    if power == -1 and not v_ext > 0:
        raise ProfileError(f"fixed point: {source} must stay > 0 for 1/{source}; raise [tunable] {source} low end")
    vmax = factor * (v_ext ** power)
    cq, fc = fx.factor_q(factor)
    if frac is None:
        frac = (_fine_const if fine else _const)(name, vmax, doc).frac
    while True:
        q_max = fx.gain_q(ext_b, power, cq, fc, frac)
        if q_max < INT32_MAX or frac == 0:
            break
        frac -= 1
    if q_max >= INT32_MAX:
        raise ProfileError(f"fixed point: {name} = {vmax:g} at the end of [tunable] {source} does not fit int32; "
                           f"narrow the box")
    if power == -1:
        # the rescale 2^(frac - fc - x) / m must stay in 0..32 over the whole box
        for b in (lo_b, hi_b):
            x = ((b >> 23) & 0xFF) - 150 if (b >> 23) & 0xFF else -149
            if not 0 <= frac - fc - x <= 32:
                raise ProfileError(f"fixed point: 1/{source} over [tunable] {source} = [{lo:g}, {hi:g}] needs a "
                                   f"rescale of {frac - fc - x} bits (0..32); narrow the box")
    g = RuntimeGain(name, source, power, factor, frac, doc, cq, fc,
                    fx.gain_q(fx.f32_bits_of(p.gain_value(source)), power, cq, fc, frac), q_max)
    d.gains[name] = g
    return g


def _slots(d: FixedDesign) -> None:
    from .contract import TUNABLE_BY_LAW

    d.slots = tuple(g.key for g in TUNABLE_BY_LAW[d.profile.law])


def front_end(p: Profile, d: FixedDesign) -> tuple[float, float, float]:
    """The stages every law shares: input clamp, estimator, set-point shaping, and the differences
    z - r, v - r', a - r'' (formats of z, v, a narrowed to hold them).  Fills `d`; returns the
    largest |z - r| (µm), |v - r'| (µm/s), |a - r''| (µm/s^2)."""
    S, C = d.signals, d.consts
    z_lo, z_hi = (x * 1e6 for x in p.depth_range_m)
    if z_hi > INT32_MAX or z_lo < -INT32_MAX:
        raise ProfileError(f"fixed point: [sensor] depth_range_m {p.depth_range_m} m does not fit int32 µm")
    d.ints.update(Z_LO=int(math.ceil(z_lo)), Z_HI=int(math.floor(z_hi)))
    # --- estimator (l1 bounds over any input sequence inside the sensor range)
    est = estimator_l1(p)
    ref = reference_l1(p)
    zb = [_bound(est[k], z_lo, z_hi) for k in ("zp", "z")] + [_bound(ref["r"], z_lo, z_hi), (z_lo, z_hi)]
    lo, hi = min(b[0] for b in zb), max(b[1] for b in zb)
    S["z"] = _fmt("z", lo, hi, "µm", "depth estimate z-hat, predicted depth, shaped set-point r, residual")
    vb = [_bound(est[k], z_lo, z_hi) for k in ("vp", "v")] + [_bound(ref["r1"], z_lo, z_hi)]
    S["v"] = _fmt("v", min(b[0] for b in vb), max(b[1] for b in vb), "µm/s", "rate estimate, r'")
    ab = [_bound(est["a"], z_lo, z_hi), _bound(ref["r2"], z_lo, z_hi)]
    S["a"] = _fmt("a", min(b[0] for b in ab), max(b[1] for b in ab), "µm/s^2", "acceleration estimate, r''")
    rb = _bound(est["res"], z_lo, z_hi)
    if max(abs(rb[0]), abs(rb[1])) > max(abs(S["z"].lo), abs(S["z"].hi)):
        S["z"] = _fmt("z", min(S["z"].lo, rb[0]), max(S["z"].hi, rb[1]), "µm", S["z"].doc)

    g, h, k = estimator_gains(p.estimator_bandwidth_hz, p.dt)
    dt = p.dt
    C["DT"] = _const("DT", dt, "control period, s")
    C["DT2H"] = _const("DT2H", 0.5 * dt * dt, "dt^2/2, s^2")
    C["EST_G"] = _const("EST_G", g, "estimator gain g")
    C["EST_H"] = _const("EST_H", h / dt, "estimator gain h/dt, 1/s")
    C["EST_K"] = _const("EST_K", 2 * k / dt**2, "estimator gain 2k/dt^2, 1/s^2")
    C["WN2"] = _const("WN2", p.reference_wn**2, "reference wn^2, 1/s^2")
    C["TWO_WN"] = _const("TWO_WN", 2 * p.reference_wn, "reference 2 wn, 1/s")

    # --- errors in the profile's length unit
    dz = max(abs(S["z"].lo - S["z"].hi), abs(S["z"].hi - S["z"].lo))
    dv = max(abs(S["v"].lo), abs(S["v"].hi)) * 2
    da = max(abs(S["a"].lo), abs(S["a"].hi)) * 2
    S["dz"] = _fmt("dz", -dz, dz, "µm", "z-hat - r")
    S["dv"] = _fmt("dv", -dv, dv, "µm/s", "v-hat - r'")
    S["da"] = _fmt("da", -da, da, "µm/s^2", "a-hat - r''")
    # z - r, v - r', a - r'' are formed in the formats of z, v, a: those must hold the differences
    for base, diff in (("z", "dz"), ("v", "dv"), ("a", "da")):
        S[base].frac = min(S[base].frac, S[diff].frac)
        S[diff].frac = S[base].frac
    sh_ = d.shift
    d.ints.update(
        SH_V_DT_Z=sh_("v", "DT", "z"), SH_A_DT2H_Z=sh_("a", "DT2H", "z"), SH_A_DT_V=sh_("a", "DT", "v"),
        SH_Z_G_Z=sh_("z", "EST_G", "z"), SH_Z_H_V=sh_("z", "EST_H", "v"), SH_Z_K_A=sh_("z", "EST_K", "a"),
        SH_Z_WN2_A=sh_("z", "WN2", "a"), SH_V_2WN_A=sh_("v", "TWO_WN", "a"), SH_A_DT_V2=sh_("a", "DT", "v"),
        SH_V_DT_Z2=sh_("v", "DT", "z"),
    )
    d.ints["SHAPING_STEP"] = 1 if p.reference_shaping == "step" else 0
    d.ints["PWM_NEUTRAL"] = int(round(p.neutral_us))
    d.ints["PWM_LO_INC"] = int(math.ceil(p.u_cl))
    d.ints["PWM_HI_INC"] = int(math.floor(p.u_cr))
    # the zm << f_z input lift must fit
    if max(abs(z_lo), abs(z_hi)) * 2 ** S["z"].frac > INT32_MAX:
        raise ProfileError(f"fixed point: depth range {p.depth_range_m} m in Q{S['z'].frac} µm overflows")
    return dz, dv, da


def design(profile: Profile, compensation: bool | None = None) -> FixedDesign:
    """Derive every signal's range and format for `profile`; raise ProfileError if any cannot fit."""
    p = profile
    comp = p.deadzone_compensation if compensation is None else compensation
    d = FixedDesign(p, comp)
    S, C = d.signals, d.consts
    L_um = p.length_unit_m * 1e6
    z_lo, z_hi = (x * 1e6 for x in p.depth_range_m)
    dz, dv, da = front_end(p, d)
    dt = p.dt
    C["INV_L"] = _const("INV_L", 1.0 / L_um, "1 / length unit, per µm")
    S["e"] = _fmt("e", -dz / L_um, dz / L_um, "L", "e = z - z_d")
    S["e1"] = _fmt("e1", -dv / L_um, dv / L_um, "L/s", "e'")
    S["e2"] = _fmt("e2", -da / L_um, da / L_um, "L/s^2", "e''")
    # the law's gains are run-time values (st->gains): every range below holds over the whole
    # [tunable] box, with each derived constant at its largest value there
    _slots(d)
    two_lam = _gain(d, "TWO_LAM", "lambda", 1, 2.0, "2 lambda").max_value
    lam2 = _gain(d, "LAM2", "lambda", 2, 1.0, "lambda^2").max_value
    s_max = da / L_um + two_lam * dv / L_um + lam2 * dz / L_um
    S["s"] = _fmt("s", -s_max, s_max, "L/s^2", "sliding surface s (eq. 20), also s_eps")
    _gain(d, "EPS", "epsilon", 1, 1.0, "epsilon (L/s^2)")
    _gain(d, "INV_EPS", "epsilon", -1, 1.0, "1/epsilon")
    _gain(d, "EPS_S", "epsilon", 1, 1.0, "epsilon in the format of s", frac=S["s"].frac)
    S["sat"] = Signal("sat", -1.0, 1.0, Q_SAT, "1", "sat(s/epsilon)")

    # --- fuzzy memberships: d = (x - c)/sigma, q = d^2/2, mu = exp(-q) from a table
    n_in = len(p.fuzzy_inputs)
    n_rules = p.n_rules
    dmax = max((row[-1] - row[0]) / w for row, w in zip(p.fuzzy_centres, p.fuzzy_widths))
    q_max = dmax * dmax / 2
    f_mu = min(30, int(math.floor(math.log2(INT32_MAX / (q_max * 1.01 + 1)))),
               int(math.floor(math.log2(INT32_MAX / (n_rules * 1.01)))))
    if f_mu < 12:
        raise ProfileError(f"fixed point: fuzzy system of {n_rules} rules over {dmax:.3g} sigma leaves {f_mu} "
                           f"fraction bits for memberships; use fewer rules or wider sets")
    # the weight sum is at least the product over inputs of the membership at half the widest gap
    w_min = 1.0
    for row, w in zip(p.fuzzy_centres, p.fuzzy_widths):
        gap = max(b - a for a, b in zip(row, row[1:])) if len(row) > 1 else 0.0
        w_min *= math.exp(-0.5 * (0.5 * gap / w) ** 2)
    # the normalisation divides once: rec = 2^(30 + SH_REC) / sum, then xi = w * rec >> SH_REC;
    # SH_REC is the largest shift that keeps rec in int32 for the smallest possible sum
    w_min_q = w_min * 0.99 * 2**f_mu
    sh_rec = int(math.floor(math.log2(INT32_MAX * w_min_q))) - 30
    if sh_rec < 8:
        raise ProfileError(f"fixed point: fuzzy sets too far apart for their widths (weight sum down to {w_min:.3g}); "
                           f"widen [fuzzy] widths")
    d.ints["SH_REC"] = min(sh_rec, 62 - 30)
    S["mu"] = Signal("mu", 0.0, 1.0, f_mu, "1", "memberships, rule weights, q = d^2/2 (same format)")
    S["q"] = Signal("q", 0.0, q_max, f_mu, "1", "q = ((x - c)/sigma)^2 / 2")
    S["d"] = _fmt("d", -dmax, dmax, "sigma", "(x - c)/sigma")
    S["xi"] = Signal("xi", 0.0, 1.0, Q_SAT, "1", "normalised basis Xi")
    d.ints["N_IN"] = n_in
    d.ints["N_SETS"] = p.fuzzy_sets
    d.ints["N_RULES"] = n_rules
    kx = f_mu - TABLE_STEP_LOG2
    n_pts = int(math.ceil(q_max * 2**TABLE_STEP_LOG2)) + 2
    # the table's values on the grid 2^-15 (the C stores them as uint16, exp(0) = 2^15, and shifts
    # them left by EXP_S = f_mu - 15 into Q.f_mu), cut after its first 0: beyond it interp_u
    # returns the last point, 0, as the longer table would (docs/fixed-point.md)
    s_exp = max(0, f_mu - 15)
    t15 = fx.exp_neg_table(f_mu - s_exp, kx - s_exp, n_pts)
    n_pts = next((i + 1 for i, v in enumerate(t15) if v == 0), n_pts)
    d.ints["EXP_K"] = kx
    d.ints["EXP_N"] = n_pts
    d.ints["EXP_S"] = s_exp
    d.exp_table = tuple(v << s_exp for v in t15[:n_pts])
    src = {"e": "e", "de": "e1"}
    d.ints["IN_SRC"] = [0 if src[n] == "e" else 1 for n in p.fuzzy_inputs]  # type: ignore[assignment]
    cent, invs = [], []
    for i, (name, row, w) in enumerate(zip(p.fuzzy_inputs, p.fuzzy_centres, p.fuzzy_widths)):
        fsig = S[src[name]]
        # centres in the input's format; inputs are in L (e) or L/s (e')
        cent.append([fx.QFormat(fsig.frac, -1e12, 1e12).to_int(c * 1e6 / L_um) for c in row])
        C[f"INV_SIG{i}"] = _const(f"INV_SIG{i}", L_um / (w * 1e6), f"1/sigma of input {i} ({name}), per L")
        invs.append(f"INV_SIG{i}")
    d.ints["CENTRES"] = cent  # type: ignore[assignment]

    # --- adaptive states and command
    om1, om2 = p.omega1, p.omega2
    a_max = _gain(d, "DT_GAMMA", "gamma", 1, dt, "dt gamma").max_value * s_max
    inc_max = _gain(d, "DT_KAPPA", "kappa", 1, dt, "dt kappa").max_value * s_max
    ext = p.law == "abcx"
    if ext:  # the extended ABC: the adaptation step dl and the terms it feeds (docs/fixed-point.md)
        x = p.ext
        if x["feedforward"]:
            raise ProfileError("fixed point: [extensions] feedforward is in the float references only; "
                               "set feedforward = false for the generated controller")
        e_m, e1_m = dz / L_um, dv / L_um
        lam2_dt = _gain(d, "LAM2_DT", "lambda", 2, dt, "lambda^2 dt").max_value
        dt_eps = _gain(d, "DT_EPS", "epsilon", 1, dt, "dt epsilon").max_value
        gam = _gain(d, "GAMMA", "gamma", 1, 1.0, "gamma").max_value
        tg = _gain(d, "TRIM_GAMMA", "trim_gamma", 1, 1.0, "trim rate (as gamma)").max_value
        _gain(d, "DT_SIGMA", "leakage_per_s", 1, dt, "dt sigma (leakage)")
        dl_max = max(2 * e1_m + 2 * two_lam * e_m + lam2_dt * e_m + dt_eps, dt * s_max)
        S["dl"] = _fmt("dl", -dl_max, dl_max, "L/s", "adaptation step: increment of the integral of s_eps")
        a_max = max(a_max, gam * dl_max)
        om0 = x["omega0_us"] if x["trim"] else 0.0
        b_inc = tg * dl_max
    S["ga"] = _fmt("ga", -a_max, a_max, "µs", "dt gamma s_eps (Theta-hat step before Xi)")
    S["theta"] = _fmt("theta", -(om1 + a_max), om1 + a_max, "µs", "Theta-hat (before and after projection)")
    S["dm"] = _fmt("dm", 0.0, om2 + inc_max, "µs", "D_m-hat (before and after the clamp)")
    u_abs = max(abs(p.u_cl), abs(p.u_cr), abs(p.u_l) + om1 + om2, abs(p.u_r) + om1 + om2, om1 + om2)
    if ext:
        S["b"] = _fmt("b", -(om0 + b_inc), om0 + b_inc, "µs", "trim b-hat (before and after its clamp)")
        u_abs = max(u_abs, abs(p.u_l) + om0 + om1 + om2, abs(p.u_r) + om0 + om1 + om2, S["b"].hi * MARGIN)
    S["u"] = _fmt("u", -u_abs, u_abs, "µs", "u_c0, u_c, u, fuzzy output")
    fq = S["theta"].frac
    # projection: norm over theta >> sh so that the sum of squares fits in 63 bits
    t_max = (om1 + a_max) * 2**fq
    sh = 0
    while n_rules * (t_max / 2**sh) ** 2 >= 2**62:
        sh += 1
    d.ints["PROJ_SH"] = sh
    d.ints["OM1_R"] = int(round(om1 * 2 ** (fq - sh)))
    d.ints["OM2_Q"] = fx.QFormat(S["dm"].frac, 0, om2).to_int(om2)
    uq = lambda x: fx.QFormat(S["u"].frac, -u_abs, u_abs).to_int(x)  # noqa: E731
    d.ints.update(U_L=uq(p.u_l), U_R=uq(p.u_r), U_CL=uq(p.u_cl), U_CR=uq(p.u_cr))
    d.ints["PWM_NEUTRAL"] = int(round(p.neutral_us))
    d.ints["PWM_LO_INC"] = int(math.ceil(p.u_cl))
    d.ints["PWM_HI_INC"] = int(math.floor(p.u_cr))
    d.ints["COMP"] = 1 if comp else 0
    d.ints["SHAPING_STEP"] = 1 if p.reference_shaping == "step" else 0
    d.ints["THETA0"] = fx.QFormat(fq, -om1, om1).to_int(p.theta0_us)
    d.ints["DM0"] = fx.QFormat(S["dm"].frac, 0, om2).to_int(p.d_m0_us)

    # shifts (all checked to lie in 0..62)
    sh_ = d.shift
    d.ints.update(
        SH_DZ_E=sh_("z", "INV_L", "e"), SH_DV_E1=sh_("v", "INV_L", "e1"), SH_DA_E2=sh_("a", "INV_L", "e2"),
        SH_E2_S=sh_("e2", None, "s"), SH_E1_S=sh_("e1", "TWO_LAM", "s"), SH_E_S=sh_("e", "LAM2", "s"),
        SH_S_SAT=sh_("s", "INV_EPS", "sat"), SH_SAT_S=sh_("sat", "EPS", "s"),
        SH_MU_MU=S["mu"].frac,
        SH_FZ=S["theta"].frac + Q_SAT - S["u"].frac, SH_DSAT=S["dm"].frac + Q_SAT - S["u"].frac,
        SH_S_GA=sh_("s", "DT_GAMMA", "ga"), SH_GA_XI=S["ga"].frac + Q_SAT - S["theta"].frac,
        SH_S_DK=sh_("s", "DT_KAPPA", "dm"), SH_U_PWM=S["u"].frac,
    )
    for i, name in enumerate(p.fuzzy_inputs):
        fin = S[src[name]].frac
        n = fin + C[f"INV_SIG{i}"].frac - S["d"].frac
        if not 0 <= n <= 62:
            raise ProfileError(f"fixed point: membership shift for input {name} = {n}; adjust [fuzzy] widths")
        d.ints[f"SH_X_D{i}"] = n
    d.ints["SH_D_Q"] = 2 * S["d"].frac - f_mu + 1
    for key in ("SH_GA_XI", "SH_FZ", "SH_DSAT", "SH_D_Q"):
        if not 0 <= d.ints[key] <= 62:
            raise ProfileError(f"fixed point: {key} = {d.ints[key]} out of 0..62; adjust the profile's bounds")
    if ext:
        _design_ext(p, d, om0)
    # the zm << f_z input and the e2 -> s rescale must fit
    if max(abs(z_lo), abs(z_hi)) * 2 ** S["z"].frac > INT32_MAX:
        raise ProfileError(f"fixed point: depth range {p.depth_range_m} m in Q{S['z'].frac} µm overflows")
    # the normalisation's sum fits int32 and every rule has weight > 0 somewhere
    if n_rules * 2**f_mu > INT32_MAX:
        raise ProfileError(f"fixed point: {n_rules} rules overflow the weight sum")
    plain_ops(d)
    return d


def _rnd(x: int, n: int) -> int:
    """floor(x / 2^n + 1/2) for x >= 0, any size (fixedpoint.shr_round without its int64 domain):
    the bound of shr_round on an operand bounded by x."""
    return x if n == 0 else (x + (1 << (n - 1))) >> n


def _sig_bound(d: FixedDesign, name: str) -> int:
    """The integer bound the analysis claims for a signal: max(|lo|, |hi|) * MARGIN in its format."""
    g = d.signals[name]
    return min(INT32_MAX + 1, math.ceil(max(abs(g.lo), abs(g.hi)) * MARGIN * 2**g.frac))


def front_plain(d: FixedDesign) -> bool:
    """FRONT: the estimator and the set-point shaping (codegen/templates/_fixed_front_stages.c.j2)
    without clamp tests.  Premises (the analysis, front_end): at the start of a step z-hat and r
    lie in the range of z, v-hat and r' in that of v, a-hat and r'' in that of a, and so do the
    predicted depth and the residual (z), the predicted rate (v) and the new r'' (a): a sum whose
    result is one of those has that signal's bound.  Every product is bounded from its operands'
    bounds (exact integers), as is z_d - r.  True when every bound fits int32.  The depth and
    set-point lifts keep their saturating form."""
    I = d.ints
    bz, bv, ba = _sig_bound(d, "z"), _sig_bound(d, "v"), _sig_bound(d, "a")
    m = lambda b, c, sh: _rnd(b * abs(d.c(c)), I[sh])  # noqa: E731
    zl = max(abs(I["Z_LO"]), abs(I["Z_HI"])) * 2 ** d.f("z")
    dr = zl + bz                                                   # z_d - r
    vals = [
        m(bv, "DT", "SH_V_DT_Z"), m(ba, "DT2H", "SH_A_DT2H_Z"),
        m(bv, "DT", "SH_V_DT_Z") + m(ba, "DT2H", "SH_A_DT2H_Z"),    # v dt + a dt^2/2
        bz, bv, ba,                                                # zp, res, z; vp, v; a, r''; r', r
        m(ba, "DT", "SH_A_DT_V"),
        m(bz, "EST_G", "SH_Z_G_Z"), m(bz, "EST_H", "SH_Z_H_V"), m(bz, "EST_K", "SH_Z_K_A"),
        dr, m(dr, "WN2", "SH_Z_WN2_A"), m(bv, "TWO_WN", "SH_V_2WN_A"),
        m(ba, "DT", "SH_A_DT_V2"), m(bv, "DT", "SH_V_DT_Z2"),
    ]
    d.bounds["FRONT_MAX"] = max(vals)
    return max(vals) <= INT32_MAX


def surface_plain(d: FixedDesign) -> bool:
    """SURF: e, e', e'' and s (eq. 20) without clamp tests.  Premises: z - r, v - r', a - r'' within
    the analysed ranges dz, dv, da; s within the range of s.  e = (z - r) / L etc. and the two
    gain products are bounded from those (the gains at the top of their [tunable] box); the
    partial sum e''-term + 2 lambda e' from its terms.  sat(s/epsilon) and s_eps keep theirs."""
    I, G = d.ints, d.gains
    m = lambda b, q, sh: _rnd(b * q, I[sh])  # noqa: E731
    e = m(_sig_bound(d, "dz"), d.c("INV_L"), "SH_DZ_E")
    e1 = m(_sig_bound(d, "dv"), d.c("INV_L"), "SH_DV_E1")
    e2 = m(_sig_bound(d, "da"), d.c("INV_L"), "SH_DA_E2")
    t1 = m(e1, G["TWO_LAM"].q_max, "SH_E1_S")
    t0 = m(e, G["LAM2"].q_max, "SH_E_S")
    t = _rnd(e2, I["SH_E2_S"]) + t1
    vals = [_sig_bound(d, "dz"), _sig_bound(d, "dv"), _sig_bound(d, "da"), e, e1, e2, t1, t0, t,
            _sig_bound(d, "s")]
    d.bounds["SURF_MAX"] = max(vals)
    return max(vals) <= INT32_MAX


def plain_ops(d: FixedDesign) -> None:
    """Which saturating operations of the step provably never clamp; the C emits them plain.

    The bounds are integers: the rounding shift of the primitives applied to the extreme operands
    (_rnd; shr_round is monotone and |shr_round(-p, n)| <= shr_round(p, n)), so `True` is a proof,
    not an estimate, given the premises named here.  The twin keeps the saturating operation and
    counts a clamp, so a wrong premise would show in lockstep (sat_events and the value).

    MEMB (memberships): the input is clamped to [c_0, c_last], so |x - c_j| <= W = c_last - c_0;
    |d| <= D = shr_round(W inv_sigma, SH_X_D); q <= shr_round(D^2, SH_D_Q).  Structural.
    THETA (the Theta-hat step): at the start of a step |theta_k| <= T = (OM1_R + 3) 2^PROJ_SH
    (the ball: |tr_k| <= norm <= OM1_R, or the rounding of a projection by scale <= 2^30) or
    OM1_Q + 1 (the box); |ga| <= the analysed range of ga (its format's margin, the premise of
    every format here); xi <= X = 2^30 + 2^(30 - SH_REC) + 1; the step |ga xi| 2^-SH_GA_XI <= S;
    with leakage t - t dt_sigma first, |t dt_sigma| 2^-SH_TH_SIG <= L (dt_sigma at the top of its
    [tunable] box); plain when T + L + S <= INT32_MAX.
    """
    I = d.ints
    widths = []
    for i, row in enumerate(I["CENTRES"]):
        w = row[-1] - row[0]
        dd = _rnd(w * d.c(f"INV_SIG{i}"), I[f"SH_X_D{i}"])
        widths.append((w, dd))
    dmax = max(dd for _, dd in widths)
    qmax = _rnd(dmax * dmax, I["SH_D_Q"])
    d.bounds.update(MEMB_W=max(w for w, _ in widths), MEMB_D=dmax, MEMB_Q=qmax)
    d.plain["MEMB"] = all(w <= INT32_MAX and dd <= INT32_MAX for w, dd in widths) and qmax <= INT32_MAX
    ga = d.signals["ga"]
    ga_b = min(INT32_MAX + 1, math.ceil(max(abs(ga.lo), abs(ga.hi)) * MARGIN * 2**ga.frac))
    x_b = 2**30 + (2**30 >> I["SH_REC"]) + 1
    step = _rnd(ga_b * x_b, I["SH_GA_XI"])
    if I.get("BOX", 0):
        t_b = I["OM1_Q"] + 1
    else:
        t_b = (I["OM1_R"] + 3) * 2 ** I["PROJ_SH"]
    leak = 0
    if I.get("LEAK", 0):  # t - t dt_sigma: |t dt_sigma| 2^-SH_TH_SIG <= L
        leak = _rnd(t_b * d.gains["DT_SIGMA"].q_max, I["SH_TH_SIG"])
    d.bounds.update(THETA_T=t_b, THETA_LEAK=leak, THETA_STEP=step)
    d.plain["THETA"] = t_b + leak + step <= INT32_MAX
    d.plain["FRONT"] = front_plain(d)
    d.plain["SURF"] = surface_plain(d)


def _design_ext(p: Profile, d: FixedDesign, om0: float) -> None:
    """Constants and shifts of the extended ABC's stages ([extensions]); formats set in `design`."""
    S, C, x, dt = d.signals, d.consts, p.ext, p.dt
    sh_ = d.shift
    d.ints["EXT"] = 1
    d.ints["INCR"] = 1 if x["adaptation"] == "increment" else 0
    d.ints["BOX"] = 1 if x["projection"] == "box" else 0
    d.ints["TRIM"] = 1 if x["trim"] else 0
    d.ints["CLIP"] = 1 if x["clip_command"] else 0
    d.ints["LEAK"] = 1 if p.gain_box("leakage_per_s")[1] > 0 else 0
    d.ints["AW"] = 1 if x["antiwindup"] else 0
    C["DT_C"] = _const("DT_C", dt, "dt (integral form: dl = dt s_eps)")
    for a in ("e", "e1"):
        if S[a].frac < S["dl"].frac:
            raise ProfileError(f"fixed point: {a} has fewer fraction bits than the adaptation step; adjust ranges")
    d.ints.update(
        SH_E1_DL=S["e1"].frac - S["dl"].frac, SH_E_TL_DL=sh_("e", "TWO_LAM", "dl"), SH_E_L2DT_DL=sh_("e", "LAM2_DT", "dl"),
        SH_SAT_DTE_DL=sh_("sat", "DT_EPS", "dl"), SH_S_DT_DL=sh_("s", "DT_C", "dl"), SH_DL_GA=sh_("dl", "GAMMA", "ga"),
        SH_DL_B=sh_("dl", "TRIM_GAMMA", "b"), SH_TH_SIG=d.gains["DT_SIGMA"].frac,
    )
    if S["b"].frac < S["u"].frac:
        raise ProfileError("fixed point: the trim b-hat's format is coarser than u's; adjust [extensions] omega0_us")
    d.ints["SH_B_U"] = S["b"].frac - S["u"].frac
    fq = S["theta"].frac
    d.ints["OM1_Q"] = fx.QFormat(fq, -p.omega1, p.omega1).to_int(p.omega1)
    d.ints["OM0_Q"] = fx.QFormat(S["b"].frac, -max(om0, 1e-9), max(om0, 1e-9)).to_int(om0)
    uq = lambda v: fx.QFormat(S["u"].frac, -S["u"].hi, S["u"].hi).to_int(v)  # noqa: E731
    d.ints["CLIP_LO"] = -uq(p.u_l - p.u_cl)
    d.ints["CLIP_HI"] = uq(p.u_cr - p.u_r)


@dataclass
class FineConst(Const):
    """A small constant (a gain per µm) with more than 31 fraction bits: as many as int32 holds."""

    @property
    def q(self) -> int:
        from fractions import Fraction

        v = Fraction(self.value) * 2**self.frac
        n = int(abs(v) + Fraction(1, 2))  # round half away from zero
        return n if v >= 0 else -n


def _fine_const(name: str, value: float, doc: str) -> Const:
    a = abs(value)
    frac = 62 if a == 0 else max(0, min(62, int(math.floor(math.log2(INT32_MAX / a)))))
    while frac > 0 and round(a * 2**frac) > INT32_MAX:
        frac -= 1
    if round(a * 2**frac) > INT32_MAX:
        raise ProfileError(f"fixed point: constant {name} = {value:g} does not fit int32")
    return FineConst(name, value, frac, doc)


def format_table(d: FixedDesign) -> list[dict]:
    """Rows for docs/fixed-point.md and `abcdepth verify --json`: name, range, Q format, LSB."""
    return [{"signal": s.name, "lo": s.lo, "hi": s.hi, "unit": s.unit, "q": f"Q{31 - s.frac}.{s.frac}",
             "frac_bits": s.frac, "lsb": s.lsb, "meaning": s.doc} for s in d.signals.values()]
